"""`mauv mission` end to end: planning errors before any simulation, one short mission flown in SITL."""

import json
import math

import pytest
from typer.testing import CliRunner

from mauv.cli import app
from mauv.mission.planner import MissionPlanningError
from mauv.mission.runner import prepare_mission, travel_time_estimate
from mauv.sim import sitl
from mauv.sim.log import read_parquet

runner = CliRunner()

SHORT_PIPE = """
[world]
name = "short"
description = "1.6 m straight 160 mm ID pipe"
start = "a"
target = "b"
[[node]]
name = "a"
position_m = [0.0, 0.0, 1.0]
[[node]]
name = "b"
position_m = [1.6, 0.0, 1.0]
[[pipe]]
name = "p"
from = "a"
to = "b"
inner_diameter_mm = 160.0
"""


def test_targets_the_vehicle_cannot_reach_fail_before_simulating():
    with pytest.raises(MissionPlanningError, match="branch_4in"):
        prepare_mission("lab", "r1", "dead_end_4in")
    with pytest.raises(MissionPlanningError, match="nowhere"):
        prepare_mission("lab", "r1", "nowhere")


def test_cli_reports_planning_errors_with_exit_code_2(tmp_path):
    result = runner.invoke(app, ["mission", "--target", "dead_end_4in", "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert "branch_4in" in result.output
    assert not any(tmp_path.iterdir())  # nothing simulated, nothing written


def test_mission_system_is_sitl_and_lasts_long_enough():
    m = prepare_mission("lab")
    assert not sitl.controller_inputs_from_plant(m.system)
    assert m.system.connections["guidance.position"] == "nav.position"
    # the scan must outlast the reference's own travel time (cruise 0.3 m/s over ≈ 56 m)
    assert m.duration_s >= travel_time_estimate(m.reference) >= m.route_length_m / 0.3


def test_short_mission_flies_there_and_back_and_writes_the_run_folder(tmp_path):
    world = tmp_path / "short.toml"
    world.write_text(SHORT_PIPE)
    result = runner.invoke(app, ["mission", "--world", str(world), "--out", str(tmp_path / "runs")])
    assert result.exit_code == 0, result.output
    (folder,) = (tmp_path / "runs").iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    m = summary["metrics"]
    assert m["reached_target"] and m["returned"] and m["success"]
    # the run ends by its stop rule: 10 s (HOLD_AFTER_DONE_S) after the first whole simulated second
    # (STOP_CHECK_S) that saw "done", or at the end of its scan, whichever comes first
    scan = summary["setup"]["scan_duration_s"]
    assert m["simulated_s"] == pytest.approx(min(scan, math.ceil(m["mission_time_s"]) + 10.0), abs=1e-9)
    # the return is flown in reverse here (no room to turn in 160 mm), the weak mode of the loop
    # (docs/mission.md): it may graze the wall but never goes into it, and stays near the centre
    assert m["min_wall_clearance_mm"] > -1.0
    assert m["radial_error_rms_mm"] < 12.0
    html = (folder / "report.html").read_text()
    assert "plotly" in html and "Specification sheet" in html
    log = read_parquet(folder / "log.parquet")
    assert any(c.startswith("plant.clearance") for c in log) and any(c.startswith("guidance.progress") for c in log)


def test_a_mission_with_a_long_scan_ends_10_s_after_it_is_done(tmp_path):
    """The same short mission with a 90 s scan: it ends at the first whole second that saw
    ``guidance.done`` plus 10 s (``HOLD_AFTER_DONE_S``), long before the scan's end, and its log
    holds those 10 s of station keeping."""
    import dataclasses

    import numpy as np

    from mauv.mission.runner import HOLD_AFTER_DONE_S, run_mission

    world = tmp_path / "short.toml"
    world.write_text(SHORT_PIPE)
    m = dataclasses.replace(prepare_mission(world), duration_s=90.0)
    run = run_mission(m)
    done_at = float(run.result.time[np.flatnonzero(run.result.signals["guidance.done"] > 0.5)[0]])
    assert run.metrics["success"]
    assert run.metrics["simulated_s"] == pytest.approx(math.ceil(done_at) + HOLD_AFTER_DONE_S, abs=1e-9)
    assert run.metrics["simulated_s"] < 60.0


def _hull_clearance_along(mission, step: int = 3, turns: bool = False):
    """Min wall clearance (m) of the contact spheres with the body origin on every ``step``-th
    reference sample, body x along the tangent (any roll: spheres are checked at 8 roll angles), by
    the world's query; ``turns``: also at 6 headings between the two samples of each in-place corner."""
    import numpy as np

    from mauv.core import quaternion as quat
    from mauv.control.guidance import level_attitude
    from mauv.world.geometry import query
    from mauv.world.hull import vehicle_spheres

    ref = mission.reference
    n = int(ref.n)
    centres, radii = (np.asarray(a) for a in vehicle_spheres(mission.design))
    heading = np.asarray(ref.heading_sign)[:n, None] * np.asarray(ref.tangent)[:n]
    poses = [(np.asarray(ref.position[i]), heading[i]) for i in range(0, n, step)]
    if turns:
        corners = np.flatnonzero(np.linalg.norm(np.diff(np.asarray(ref.position)[:n], axis=0), axis=1) < 1e-9)
        for i in corners:
            for f in np.linspace(0.0, 1.0, 6):
                x = (1 - f) * heading[i] + f * heading[i + 1]
                if np.linalg.norm(x) > 1e-6:
                    poses.append((np.asarray(ref.position[i]), x / np.linalg.norm(x)))
    worst = np.inf
    for p, x in poses:
        q, _ = level_attitude(x, np.array([0.0, 1.0, 0.0]))
        for roll in np.linspace(0.0, np.pi, 8, endpoint=False):
            qr = quat.multiply(np.asarray(q), np.asarray(quat.from_euler(roll, 0.0, 0.0)))
            pts = p + np.asarray(quat.rotate(np.asarray(qr)[None], centres))
            worst = min(worst, float(np.min(np.asarray(query(mission.world.geometry, pts).clearance) - radii)))
    return worst


def test_lab_reference_keeps_the_rigid_hull_off_the_walls_in_bends():
    """Along the lab reference (bends shifted inward by mauv.mission.reference.bend_shift) the hull's
    contact spheres keep ≥ 8 mm from every wall by the world's own wall query; centred on the
    centerline the ducts would come within 2 mm of the outer wall of the 240 mm bends."""
    from mauv.mission.reference import bend_shift
    from mauv.world.hull import vehicle_spheres

    m = prepare_mission("lab")
    assert _hull_clearance_along(m) >= 0.008
    spheres = vehicle_spheres(m.design)
    assert 0.005 < bend_shift(0.24, 0.08, spheres) < 0.015


def test_return_is_nose_first_where_the_target_lets_the_hull_turn():
    import numpy as np

    lab = prepare_mission("lab")  # the target is an inspection chamber (300 mm)
    straight = prepare_mission("straight")  # 160 mm to the end: no room to turn
    n_lab, n_st = int(lab.reference.n), int(straight.reference.n)
    assert np.all(np.asarray(lab.reference.heading_sign)[:n_lab] == 1.0)
    back = np.asarray(straight.reference.leg)[:n_st] > 0.5
    assert np.all(np.asarray(straight.reference.heading_sign)[:n_st][back] == -1.0)
    assert lab.options["return"].startswith("nose first") and straight.options["return"] == "in reverse"


def test_vertical_pipe_rolls_from_the_entry_to_the_exit_pipes_level_axis():
    """In the lab's 1.5 m drop the body y set-point turns about the vertical from the level axis of
    the pipe before the drop to that of the pipe after it, along the smoothstep 3f² − 2f³ of the
    fraction f of the travel time (∫ ds / v of the reference's speeds) through the straight part
    of the near-vertical run — not in the bends into and out of it: going down (east → down →
    north) starboard turns from south to east; coming up (south → up → west) from west to north."""
    import numpy as np

    from mauv.mission.reference import roll_axes

    m = prepare_mission("lab")
    r, n = m.reference, int(m.reference.n)
    x = np.asarray(r.tangent)[:n] * np.asarray(r.heading_sign)[:n, None]
    s = np.asarray(r.s)[:n]
    v = np.asarray(r.speed)[:n]
    tau = np.r_[0.0, np.cumsum(np.diff(s) / np.maximum(0.5 * (v[1:] + v[:-1]), 0.01))]
    vertical = np.abs(x[:, 2]) > 0.866
    leg = np.asarray(r.leg)[:n]
    axes = np.asarray(r.roll_axis)[:n]
    for value, entry, exit_ in ((0, (-1.0, 0.0), (0.0, 1.0)), (1, (0.0, -1.0), (1.0, 0.0))):
        run = np.flatnonzero(vertical & (leg == value))
        assert run.size > 50 and np.all(np.diff(run) == 1)  # one drop per leg
        straight = run[np.asarray(r.curvature)[run] <= 0]
        assert straight.size > 50 and np.all(np.diff(straight) == 1)
        t0, t1 = tau[straight[0]], tau[straight[-1]]
        assert 4.5 < t1 - t0 < 6.0
        f = np.clip((tau[run] - t0) / (t1 - t0), 0.0, 1.0)
        f = f * f * (3 - 2 * f)
        phi0, phi1 = np.arctan2(entry[1], entry[0]), np.arctan2(exit_[1], exit_[0])
        dphi = np.remainder(phi1 - phi0 + np.pi, 2 * np.pi) - np.pi  # the shorter way: ±90°
        assert abs(abs(dphi) - np.pi / 2) < 1e-12
        phi = phi0 + f * dphi
        np.testing.assert_allclose(axes[run], np.stack([np.cos(phi), np.sin(phi), 0 * phi], 1), atol=1e-12)
        # no roll in the bends' near-vertical parts; continuous with the level axes on either side
        bend_in, bend_out = run[run < straight[0]], run[run > straight[-1]]
        assert bend_in.size > 5 and bend_out.size > 5
        np.testing.assert_allclose(axes[bend_in][:, :2], np.tile(entry, (bend_in.size, 1)), atol=1e-12)
        np.testing.assert_allclose(axes[bend_out][:, :2], np.tile(exit_, (bend_out.size, 1)), atol=1e-12)
        np.testing.assert_allclose(axes[run[0] - 1][:2], entry, atol=1e-9)
        np.testing.assert_allclose(axes[run[-1] + 1][:2], exit_, atol=1e-9)
    # away from the vertical: the level axis ẑ × x, orthogonal to x and horizontal
    level = ~vertical
    np.testing.assert_allclose(np.sum(axes[level] * x[level], 1), 0.0, atol=1e-9)
    np.testing.assert_allclose(axes[level][:, 2], 0.0, atol=1e-12)
    assert roll_axes(np.array([[0.0, 0.0, 1.0]]), np.array([0])).shape == (1, 3)
    # without a progress coordinate every near-vertical sample takes the exit pipe's axis at once
    at_once = roll_axes(x, leg)
    np.testing.assert_allclose(at_once[vertical & (leg == 0)], [[0.0, 1.0, 0.0]] * int(np.sum(vertical & (leg == 0))),
                               atol=1e-12)


def test_perception_localisation_swaps_in_the_structured_light_fix():
    """--localisation perception: the position block is the structured-light fix, fed the true pose
    (to synthesise its camera frame) and the estimates (to convert it), and no controller or
    estimator reads the plant."""
    from mauv.perception.sensor import StructuredLightFix
    from mauv.sim import sitl

    m = prepare_mission("straight", "r1", localisation="perception")
    fix = next(b for b in m.system.blocks if b.name == "position")
    assert isinstance(fix, StructuredLightFix)
    c = m.system.connections
    assert c["position.position"] == "plant.position" and c["position.estimate_position"] == "nav.position"
    assert c["position.estimate_attitude"] == "ekf.attitude" and c["nav.position"] == "position.position"
    assert c["position.estimate_attitude_std"] == "ekf.attitude_std"
    assert not sitl.controller_inputs_from_plant(m.system)
    # the dead-reckoned estimate keeps the larger lateral process noise (docs/perception.md), the
    # in-pipe fix flies the estimator's default
    import numpy as np

    from mauv.estimation.velocity import VelocityTuning
    from mauv.mission.runner import PERCEPTION_DISTURBANCE_STD, PERCEPTION_MODEL_NOISE

    assert np.allclose(m.params["nav"].model_noise, PERCEPTION_MODEL_NOISE)
    assert np.allclose(prepare_mission("straight", "r1").params["nav"].model_noise, VelocityTuning().model_noise)
    # and the smaller prior on the unmodelled surge acceleration (docs/perception.md, "σ_d on surge")
    assert np.allclose(m.params["nav"].disturbance_std, PERCEPTION_DISTURBANCE_STD)
    assert np.allclose(prepare_mission("straight", "r1").params["nav"].disturbance_std,
                       VelocityTuning().disturbance_std_m_s2)
    # the guidance confirms the arrival and creeps over the dead-reckoning budget, counting the
    # estimator's landmarks; the in-pipe mission does neither
    from mauv.mission.runner import PERCEPTION_GUIDANCE

    guidance = next(b for b in m.system.blocks if b.name == "guidance")
    assert guidance.confirm_arrival and guidance.drift_budget
    assert c["guidance.landmarks"] == "nav.landmarks_accepted"
    assert float(m.params["guidance"].approach_drift) == PERCEPTION_GUIDANCE["approach_drift"] > 0
    in_pipe = prepare_mission("straight", "r1")
    plain = next(b for b in in_pipe.system.blocks if b.name == "guidance")
    assert not (plain.confirm_arrival or plain.drift_budget) and float(in_pipe.params["guidance"].approach_drift) == 0
    # the blind final creep asks the surge loop for its crawl floor, wired guidance → setpoint → surge
    assert float(m.params["guidance"].crawl_floor) == 1.0 and float(in_pipe.params["guidance"].crawl_floor) == 0.0
    assert c["setpoint.surge_crawl"] == "guidance.surge_crawl" and c["surge.surge_crawl"] == "setpoint.surge_crawl"
    # the dead-reckoning estimator's blockage drag follows the map's local radius (the chamber's is
    # not the pipe's); the in-pipe one keeps the route's median radius
    nav = next(b for b in m.system.blocks if b.name == "nav")
    assert nav.local_pipe and c["nav.pipe_radius"] == "guidance.pipe_radius"
    assert not next(b for b in in_pipe.system.blocks if b.name == "nav").local_pipe
    assert "nav.pipe_radius" not in in_pipe.system.connections
    # and it is held behind the light the camera still sees ahead (one-sided bounds)
    assert nav.along_bound and c["nav.position_axis_bound"] == "position.along_bound"
    # the target stop leaves the camera's light on the wall, the home stop lies just past the end's
    # landmark (sight_inset); the in-pipe ones are the default inset, the whole hull inside the pipe
    from mauv.mission.runner import PERCEPTION_HOME_LANDMARK_LEAD_M, PERCEPTION_RIG, PERCEPTION_TARGET_SIGHT_M
    from mauv.perception.rig import load_rig
    from mauv.perception.sensor import sight_inset

    def insets(mission):
        ref, world = mission.reference, mission.world
        pos = np.asarray(ref.position)
        return (float(np.linalg.norm(pos[int(ref.target_index)] - world.node_position(mission.target))),
                float(np.linalg.norm(pos[int(ref.n) - 1] - world.node_position(mission.start))))

    rig, hull_in = load_rig(PERCEPTION_RIG), 0.5 * in_pipe.route.hull_length + in_pipe.route.margin
    target, home = insets(m)
    assert target == pytest.approx(sight_inset(rig, m.world, m.target, PERCEPTION_TARGET_SIGHT_M))
    assert home == pytest.approx(sight_inset(rig, m.world, m.start, -PERCEPTION_HOME_LANDMARK_LEAD_M))
    assert target > hull_in + 0.05 and home > hull_in
    assert insets(in_pipe) == pytest.approx((hull_in, hull_in))
    with pytest.raises(ValueError, match="allowed in-pipe, suite, perception"):
        prepare_mission("straight", "r1", localisation="sonar")


def test_bend_shift_for_a_crabbed_hull_matches_a_3d_rigid_transform():
    """bend_shift(…, crab) against a brute force: the hull's spheres rotated in 3-D about the bend
    normal (nose towards the bend centre), placed at radius R − δ, their distance to the torus'
    centre circle measured directly, over a δ grid and 12 roll angles."""
    import math

    import numpy as np

    from mauv.mission.reference import bend_shift
    from mauv.vehicle.design import load_design
    from mauv.world.hull import vehicle_spheres

    centres, radii = (np.asarray(a, float) for a in vehicle_spheres(load_design("r1")))
    R, rho = 0.24, 0.08

    def worst(delta, crab):
        w = np.inf
        for roll in np.linspace(0.0, 2 * np.pi, 12, endpoint=False):
            c, s = math.cos(roll), math.sin(roll)
            body = centres @ np.array([[1, 0, 0], [0, c, s], [0, -s, c]])      # roll about body x
            # bend plane x–y, centre of the bend at the origin, hull origin at (0, −(R − δ)), body x
            # along +x, body y towards the centre (+y); crab turns the nose towards the centre
            ca, sa = math.cos(crab), math.sin(crab)
            px = body[:, 0] * ca - body[:, 1] * sa
            py = -(R - delta) + body[:, 0] * sa + body[:, 1] * ca
            dist = np.hypot(np.hypot(px, py) - R, body[:, 2])                    # to the centre circle
            w = min(w, float(np.min(rho - dist - radii)))
        return w

    for crab_deg in (0.0, 4.0):
        crab = math.radians(crab_deg)
        delta = bend_shift(R, rho, (centres, radii), crab)
        grid = np.arange(0.0, 0.03, 2e-4)
        best = grid[int(np.argmax([worst(d, crab) for d in grid]))]
        assert abs(delta - best) <= 1e-3, (crab_deg, delta, best)
        assert worst(delta, crab) >= max(worst(d, crab) for d in grid) - 2e-4
    # the crab-aware line keeps more clearance for the crabbed hull than the tangent one
    assert worst(bend_shift(R, rho, (centres, radii), math.radians(4.0)), math.radians(4.0)) > \
        worst(bend_shift(R, rho, (centres, radii)), math.radians(4.0)) + 1e-3


def test_chord_bends_keep_the_predicted_clearance_by_the_worlds_wall_query():
    """A lab reference with every bend flown as 8 chords (stop and turn in place at each vertex):
    the hull's spheres, with the body origin on each reference sample along its chord, and swept
    through the in-place turn at each vertex, keep at least the clearance chord_shift predicts from
    its in-plane bend geometry — checked by the world's own 3-D wall query at 8 roll angles — and
    the prediction is tight (within 1 mm). Every vertex is a stop with a duplicate sample that
    carries the next chord's direction, and chord samples are straight (curvature 0)."""
    import math

    import numpy as np

    from mauv.mission.reference import chord_shift
    from mauv.world.hull import vehicle_spheres

    m = prepare_mission("lab", reference_options={"bend_chords": 8})
    ref = m.reference
    n = int(ref.n)
    _, predicted = chord_shift(0.24, 0.08, math.pi / 2, vehicle_spheres(m.design), 8)
    assert 0.004 < predicted < 0.009
    measured = _hull_clearance_along(m, step=1, turns=True)
    assert measured >= predicted - 5e-4, (measured, predicted)
    assert measured <= predicted + 1e-3, (measured, predicted)
    pos, stop = np.asarray(ref.position)[:n], np.asarray(ref.stop)[:n]
    dup = np.flatnonzero(np.linalg.norm(np.diff(pos, axis=0), axis=1) < 1e-9)
    assert np.all(stop[dup] == 1.0)
    # 4 bends × 9 vertices per leg, plus the target's reversal
    assert len(dup) == 2 * 4 * 9 + 1
    assert np.all(np.asarray(ref.curvature)[:n] == 0.0)  # no arc left


def test_fly_variants_flies_every_variant_on_the_same_plants_and_noise(tmp_path):
    """Common random numbers: two identical variants give bit-identical members plant by plant,
    while the plants (and their noise keys) differ from one another; the plant block cannot be a
    variant."""
    import numpy as np

    from mauv.core.pytree import replace
    from mauv.mission.runner import fly_variants

    world = tmp_path / "short.toml"
    world.write_text(SHORT_PIPE)
    m = prepare_mission(world)
    rate = replace(m.params["rate"], reversal_band=np.asarray(0.1))
    result = fly_variants(m, 2, "rate", [rate, rate], duration=0.5)
    pos = np.asarray(result.signals["plant.position"])
    assert pos.shape[0] == 4 and np.all(np.isfinite(pos))
    np.testing.assert_array_equal(pos[:2], pos[2:])
    assert np.max(np.abs(pos[0] - pos[1])) > 0.0
    with pytest.raises(ValueError, match="'plant'"):
        fly_variants(m, 2, "plant", [m.params["plant"]])
    with pytest.raises(ValueError, match="members = 0"):
        fly_variants(m, 0, "rate", [rate])
    with pytest.raises(ValueError, match="0 variants"):
        fly_variants(m, 2, "rate", [])
