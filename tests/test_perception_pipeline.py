"""Frame → pose end to end: rendered images of known poses in the shipped worlds, read back by the
perception front end (ridges, curves, labels, bearings, solver) and compared with the true geometry
(the world's wall, the camera's true pose) — plus frames that must be flagged."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

from mauv.core import quaternion as quat
from mauv.perception import camera, pipeline, render
from mauv.perception.rig import load_rig
from mauv.world.network import load_world


def _frame(rig, world, p, q, seed=0):
    net = load_world(world)
    R_wc, c = (np.asarray(x) for x in camera.camera_pose_world(rig.camera, jnp.asarray(p), jnp.asarray(q)))
    scene = render.select_scene(net.geometry, c, 0.6, render.scene_capacity(net.geometry, 0.6))
    image = np.asarray(render.render_camera(rig.camera, scene, p, q, rig.projectors(), rig.optics,
                                            jax.random.PRNGKey(seed), ground_truth=False).image)
    return net, image, R_wc, c


@pytest.fixture(scope="module")
def pipe_case():
    rig = load_rig("r1_pipe")
    p = np.array([2.0, 0.009, 1.0 - 0.006])           # straight world: axis y = 0, z = 1 m, along north
    q = quat.from_euler(0.3, math.radians(4.0), math.radians(-6.0))
    net, image, R_wc, c = _frame(rig, "straight", p, q)
    return rig, image, R_wc, c


def test_pipe_pose_from_a_rendered_frame(pipe_case):
    rig, image, R_wc, c = pipe_case
    pose, det = pipeline.pipe_pose_from_image(image, rig, 0.08)
    assert bool(pose.reliable)
    assert det.counts.tolist() == [200, 200] and det.n_outliers == 0
    a_true = R_wc.T @ np.array([1.0, 0.0, 0.0])
    off_true = R_wc.T @ (c - np.array([c[0], 0.0, 1.0]))
    assert np.linalg.norm(np.asarray(pose.offset) - off_true) < 5e-5            # < 0.05 mm
    assert math.degrees(math.acos(abs(float(np.asarray(pose.axis) @ a_true)))) < 0.05


def test_half_a_frame_is_flagged_not_trusted(pipe_case):
    """Blank the left half of the image: every ring is seen over < 180° → unreliable."""
    rig, image, _, _ = pipe_case
    cut = image.copy()
    cut[:, : cut.shape[1] // 2] = 0
    pose, det = pipeline.pipe_pose_from_image(cut, rig, 0.08)
    assert not bool(pose.reliable) and np.all(np.isfinite(np.asarray(pose.offset)))


def test_an_empty_frame_gives_no_pose():
    rig = load_rig("r1_pipe")
    pose, det = pipeline.pipe_pose_from_image(np.zeros((480, 640), np.uint8), rig, 0.08)
    assert det.n_ridges == 0 and not bool(pose.reliable)


def _channel_frame(offset, euler_deg, seed):
    rig = load_rig("r1_channel")
    prim = load_world("channel").primitives[0]
    p = prim.origin + np.array([1.5, *offset])
    q = quat.from_euler(*np.radians(euler_deg))
    _, image, R_wc, c = _frame(rig, "channel", p, q, seed=seed)
    return rig, prim, image, R_wc, c, q


def test_channel_walls_from_a_rendered_frame():
    rig, prim, image, R_wc, c, q = _channel_frame((0.006, -0.004), (2.0, -3.0, 2.0), seed=3)
    g_c = R_wc.T @ np.array([0.0, 0.0, 1.0])
    planes, det = pipeline.plane_poses_from_image(image, rig, g_c, pipeline.wall_kinds(rig, q))
    hw = float(prim.half_width)
    walls = {"starboard": ([0, 1, 0], prim.origin[1] + hw), "port": ([0, -1, 0], hw - prim.origin[1]),
             "floor": ([0, 0, 1], prim.origin[2] + hw), "ceiling": ([0, 0, -1], hw - prim.origin[2])}
    for name, pl in zip(rig.names, planes):
        n_w, s_w = np.asarray(walls[name][0], float), walls[name][1]
        assert bool(pl.reliable), name
        n_err = math.degrees(math.acos(min(1.0, float(np.asarray(pl.normal) @ (R_wc.T @ n_w)))))
        assert n_err < 0.2, name
        assert abs(float(pl.distance) - (s_w - n_w @ c)) < 1e-4, name


def test_a_wall_ellipse_cut_by_the_field_of_view_is_not_trusted():
    """12 mm off-centre towards starboard and yawed 5°: the starboard ellipse runs out of the
    fisheye's 100° field (a part of an arc): no confident plane for that wall, the others fine."""
    rig, prim, image, R_wc, c, q = _channel_frame((0.012, -0.008), (2.0, -3.0, 5.0), seed=3)
    g_c = R_wc.T @ np.array([0.0, 0.0, 1.0])
    planes, det = pipeline.plane_poses_from_image(image, rig, g_c, pipeline.wall_kinds(rig, q))
    reliable = dict(zip(rig.names, (bool(pl.reliable) for pl in planes)))
    assert reliable == {"starboard": False, "port": True, "floor": True, "ceiling": True}
    assert det.n_outliers > 0


def test_perceive_render_cli_writes_the_run_folder(tmp_path):
    from mauv.cli import app

    res = CliRunner().invoke(app, ["perceive", "render", "--world", "straight", "--euler-deg", "0,2,-3",
                                   "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    folder = next(tmp_path.iterdir())
    assert {"frame.png", "overlay.png", "summary.json"} <= {p.name for p in folder.iterdir()}
    bad = CliRunner().invoke(app, ["perceive", "render", "--position", "2,0.5,1", "--out", str(tmp_path)])
    assert bad.exit_code == 2 and "not in the water" in bad.output


def test_mission_report_shows_camera_frames_along_a_logged_path():
    """frames_along renders a logged trajectory's true poses; a straight-pipe frame yields a
    confident pose, a frame in a bend does not, and the report embeds both with captions."""
    from mauv.io.mission_report import _camera_html
    from mauv.io.perceive_run import frames_along

    net = load_world("lab")
    rig = load_rig("r1_pipe")
    straight = next(p for p in net.primitives if p.kind == "straight" and p.length > 1.0)
    bend = next(p for p in net.primitives if p.kind == "arc")
    poses = []
    for prim, s in ((straight, 0.5 * straight.length), (bend, 0.5 * bend.length)):
        t = prim.tangent_at(s)
        poses.append((prim.point_at(s), quat.from_euler(0.0, -math.asin(t[2]), math.atan2(t[1], t[0]))))
    frames = frames_along(net, rig, np.array([0.0, 10.0]), np.stack([p for p, _ in poses]),
                          np.stack([np.asarray(q) for _, q in poses]), every_s=10.0)
    assert [f["t"] for f in frames] == [0.0, 10.0]
    first, second = (f["summary"]["pose"] for f in frames)
    assert first["reliable"] and first["offset_error_mm"] < 0.05
    assert not second["reliable"]
    html = _camera_html(frames, "r1_pipe")
    assert html.count("data:image/png;base64,") == 2 and "no confident pose" in html and "offset error" in html


def test_rings_falling_into_a_bend_are_not_a_confident_pipe_pose():
    """Camera 40 mm before a straight's end: the far ring (74 mm ahead) lands in the bend, off the
    cylinder the solver fits; the residual test (against the ridges' own noise) flags it, while the
    same pose 0.5 m back along the straight is confident."""
    net = load_world("lab")
    rig = load_rig("r1_pipe")
    idx = next(i for i, p in enumerate(net.primitives) if p.kind == "arc")
    bend = net.primitives[idx]
    straight = next(p for p in net.primitives if p.kind == "straight" and np.allclose(p.end, bend.start, atol=1e-6))
    t = straight.e1
    q = quat.from_euler(0.0, -math.asin(t[2]), math.atan2(t[1], t[0]))
    results = []
    for back in (0.085 + 0.04, 0.5):
        p = straight.end - back * t
        _, image, R_wc, c = _frame(rig, "lab", p, q)
        pose, det = pipeline.pipe_pose_from_image(image, rig, straight.r0)
        results.append(pose)
    near_bend, clear = results
    assert bool(clear.reliable)
    assert not bool(near_bend.reliable)
