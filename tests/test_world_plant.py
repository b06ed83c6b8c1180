"""The world plant block in the shipped `straight` world (real geometry query) against independent truth.

Truth used: the 1 kHz log itself re-read independently of the contact monitor (events); static
equilibrium (resting on the wall); the calibrated drag factor and the open-water plant at the same
state (coasting); a scipy ODE of a body dragged by the 1/7-power flow (drift); the geometry's exact
query (linearisation).
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

import mauv  # noqa: F401  (float64)
from mauv.core.block import Block
from mauv.sim.runner import SimulationDiverged, simulate
from mauv.sim.system import System
from mauv.vehicle.design import build_params, load_design
from mauv.vehicle.plant import rest_state
from mauv.world import hydro as Y
from mauv.world.contact import contact_events
from mauv.world.geometry import query
from mauv.world.network import load_world
from mauv.world.plant import WorldPlantBlock, query_points, relinearise, world_plant_params, world_state

DURATION = 1.5  # s, one compiled scan for every test
AXIS_Z = 1.0  # the straight world's pipe axis depth (m)


@dataclass(frozen=True)
class Inputs(Block):
    """Constant throttles and body wrench from the params."""

    def init(self, params, key):
        return ()

    def step(self, params, state, inputs, t):
        return (), {"throttle": jnp.asarray(params["throttle"]), "wrench": jnp.asarray(params["wrench"])}


@pytest.fixture(scope="module")
def setup():
    design = load_design("r1")
    vp = build_params(design)
    net = load_world("straight")
    system = System(
        [Inputs("inputs"), WorldPlantBlock("plant")],
        {"plant.throttle": "inputs.throttle", "plant.wrench": "inputs.wrench"},
        1e-3,
    )
    return design, vp, net, system


def run(setup, *, network=None, throttle=0.0, wrench=(0, 0, 0, 0, 0, 0), position=(1.0, 0.0, AXIS_Z),
        euler=(0.0, 0.0, 0.0), velocity=None, **kw):
    design, vp, net, system = setup
    wpp = world_plant_params(vp, network or net, design, **kw)
    q = np.roll(Rotation.from_euler("ZYX", euler[::-1]).as_quat(), 1)
    x0 = rest_state(vp, position=np.asarray(position, float), attitude=q, velocity=velocity)
    params = {"inputs": {"throttle": np.full(4, float(throttle)), "wrench": np.asarray(wrench, float)}, "plant": wpp}
    result = simulate(system, params, DURATION, jax.random.key(0), log_every=1,
                      initial_states={"plant": world_state(x0, wpp)})
    return result, wpp


def test_thrust_into_the_wall_at_an_angle_gives_one_plausible_contact_event(setup):
    r, wpp = run(setup, throttle=0.25, euler=(0.0, 0.0, np.radians(8.0)))
    s = r.signals
    events = contact_events(r.time, s, setup[2])
    assert len(events) >= 1
    ev = events[0]
    assert ev.pipe == "test_pipe" and ev.node is None
    assert 0.0 < ev.max_penetration < 2e-3
    assert 0.5 < ev.peak_acceleration < 100.0
    assert ev.peak_acceleration_physical > ev.peak_acceleration
    # the contact point is on the wall: 80 mm from the pipe axis, on the side the nose points (east)
    radial = np.hypot(ev.location[1], ev.location[2] - AXIS_Z)
    assert radial == pytest.approx(0.080, abs=2.5e-3) and ev.location[1] > 0.07
    # the monitor agrees with the 1 kHz log read independently
    pen = s["plant.penetration"]
    first = int(np.argmax(pen > 0))
    assert ev.t_start == pytest.approx(r.time[first])
    end = first + int(np.argmax(pen[first:] <= 0)) if np.any(pen[first:] <= 0) else len(pen)
    assert ev.max_penetration == pytest.approx(pen[first:end].max())
    nu, acc = s["plant.velocity"][first:end], s["plant.acceleration"][first:end]
    a_lin = acc[:, :3] + np.cross(nu[:, 3:], nu[:, :3])
    assert ev.peak_acceleration == pytest.approx(np.linalg.norm(a_lin, axis=1).max())
    assert np.all(s["plant.contact"][first:end] == 1.0)
    # the contact pushes the hull back west (−e), towards the axis
    assert s["plant.contact_force"][first + 1, 1] < 0.0


def test_resting_on_the_wall_the_normal_force_balances_the_push(setup):
    vp = setup[1]
    push = 3.0  # N down (body z = NED z for a level vehicle)
    # start touching (hull bottom 20 mm below the axis plus ≈ the static penetration)
    r, _ = run(setup, wrench=(0, 0, push, 0, 0, 0), position=(1.0, 0.0, AXIS_Z + 0.02006))
    s = r.signals
    # Hunt–Crossley damping ∝ δ is tiny at 0.06 mm: the contact rings lightly (≈ 40 Hz), so compare
    # the mean over the last 0.5 s (many periods) with the static balance
    f = s["plant.contact_force"][-500:].mean(0)
    net_weight = float(vp.weight - vp.buoyancy)
    assert f[2] == pytest.approx(-(push + net_weight), rel=5e-3)
    assert abs(f[0]) < 0.01 and abs(f[1]) < 1e-9
    assert np.abs(s["plant.velocity"][-100:, :3]).max() < 2e-3
    assert np.all(s["plant.contact"][-500:] == 1.0) and s["plant.contact_count"][-1] == 1
    assert 0.0 < s["plant.penetration"][-1] < 1e-3
    assert s["plant.clearance"][-1] == pytest.approx(-s["plant.penetration"][-1])


def test_coasting_concentric_the_drag_factor_is_the_calibration(setup):
    design, vp, net, _ = setup
    u0 = 0.6
    r_pipe, wpp = run(setup, velocity=np.array([u0, 0, 0, 0, 0, 0.0]), flow=False)
    r_open, _ = run(setup, velocity=np.array([u0, 0, 0, 0, 0, 0.0]), flow=False, in_pipe=False)
    hp = wpp.world.hydro
    sp, so = r_pipe.signals, r_open.signals
    u = sp["plant.velocity"][:, 0]
    assert np.all(u > 0.2) and np.all(np.diff(u[:500]) < 0)
    # the logged factor is the calibrated f(β(ψ), u_a) of the logged state (ψ: tilt from the pipe
    # axis, which the Munk moment slowly raises; u_a the speed along the axis)
    beta0 = Y.blockage_ratio(0.085, 0.060, 1.0, 0.080)
    rot = Rotation.from_quat(np.roll(sp["plant.attitude"], -1, axis=1))
    x_ned = rot.apply([1.0, 0.0, 0.0])
    u_axial = rot.apply(np.ascontiguousarray(sp["plant.velocity"][:, :3]))[:, 0]
    beta = Y.blockage_ratio(0.085, 0.060, x_ned[:, 0], 0.080)
    assert sp["plant.drag_factor"] == pytest.approx(np.asarray(Y.drag_factor(hp, beta, u_axial)), rel=1e-9)
    assert sp["plant.drag_factor"][0] == pytest.approx(float(Y.drag_factor(hp, beta0, u0)), rel=1e-12)
    assert so["plant.drag_factor"][0] == 1.0
    # same initial state: the extra surge force in the pipe is (f − 1)·D(u), seen through M⁻¹
    f0 = float(Y.drag_factor(hp, beta0, u0))
    d = vp.d_lin[0] * u0 + vp.d_quad[0] * u0 * u0
    extra = sp["plant.acceleration"][0] - so["plant.acceleration"][0]
    assert extra == pytest.approx(-(f0 - 1.0) * d * vp.m_inv[:, 0], rel=1e-9, abs=1e-15)
    # and the surge deceleration is f·D(u)·(M⁻¹)₁₁ (the only other force is the 3e-5 N net weight)
    assert sp["plant.acceleration"][0, 0] == pytest.approx(-f0 * d * vp.m_inv[0, 0], rel=1e-4)
    assert np.max(sp["plant.clearance"]) > 0.0 and sp["plant.contact_count"][-1] == 0


def test_a_neutral_vehicle_drifts_with_the_bulk_flow(setup, tmp_path):
    design, vp, net, _ = setup
    u_mean = 0.3
    text = net.source.read_text() if hasattr(net.source, "read_text") else open(net.source).read()
    world = tmp_path / "flowing.toml"
    world.write_text(text.replace("flow_m_s = 0.0 ", f"flow_m_s = {u_mean} "))
    flowing = load_world(world)
    r, wpp = run(setup, network=flowing, flow=True, in_pipe=True)
    s = r.signals
    u_flow = u_mean * 60.0 / 49.0  # the 1/7-power profile at the axis
    assert s["plant.flow_velocity"][0] == pytest.approx([u_flow, 0.0, 0.0])
    hp = wpp.world.hydro
    beta0 = Y.blockage_ratio(0.085, 0.060, 1.0, 0.080)
    m = vp.m_rb[0, 0] + vp.m_a[0, 0]

    def rhs(t, y):  # (m + m_A) u̇ = f(β₀, U − u)·D(U − u)
        ur = u_flow - y[0]
        return [float(Y.drag_factor(hp, beta0, ur)) * (vp.d_lin[0] * ur + vp.d_quad[0] * ur * abs(ur)) / m]

    sol = solve_ivp(rhs, (0.0, r.time[-1]), [0.0], t_eval=r.time, rtol=1e-10, atol=1e-12)
    u = s["plant.velocity"][:, 0]
    assert u[-1] > 0.1
    assert u == pytest.approx(sol.y[0], abs=3e-3 * u_flow)


def test_linearised_query_matches_the_exact_query(setup):
    design, vp, net, _ = setup
    wpp = world_plant_params(vp, net, design)
    rng = np.random.default_rng(0)
    q = np.roll(Rotation.from_euler("ZYX", [0.2, 0.1, 0.0]).as_quat(), 1)
    x0 = rest_state(vp, position=np.array([1.0, 0.005, AXIS_Z - 0.004]), attitude=q)
    p0 = np.asarray(query_points(wpp.world, x0))
    q0 = query(wpp.world.geometry, p0)
    for _ in range(5):
        dp = rng.normal(size=(1, 3)) * 1e-3
        dp = dp / np.linalg.norm(dp) * 2e-3  # the refresh distance
        exact = query(wpp.world.geometry, p0 + dp)
        lin = relinearise(q0, p0, p0 + dp)
        # the neglected curvature of the clearance R − ρ: ≤ |Δ|²/(2(ρ − |Δ|)), ρ the distance to the axis
        rho = 0.08 - np.asarray(exact.clearance)
        ok = rho > 0.01
        bound = 4e-6 / (2 * (rho[ok] - 2e-3))
        err = np.abs(np.asarray(lin.clearance) - np.asarray(exact.clearance))[ok]
        assert np.all(err <= bound + 1e-12)
        # for the points that can touch the wall (ρ > 60 mm) that is < 0.04 mm
        assert np.all(err[rho[ok] > 0.06] < 4e-5)
        assert np.asarray(lin.s) == pytest.approx(np.asarray(exact.s), abs=1e-12)


def test_a_start_pose_through_the_wall_is_a_clear_fault(setup):
    with pytest.raises(SimulationDiverged, match="passing through the wall"):
        run(setup, position=(1.0, 0.075, AXIS_Z))



def test_branch_free_plant_matches_the_exact_query_and_batches_bit_identically(setup):
    """The batch mode of the plant (fresh query every tick, contact forces always on) against the
    plant that queries the geometry in every RK4 stage, through a wall strike; and the same
    member in a vmapped batch of two (strike / coast) equals its single run."""
    from mauv.sim.runner import simulate_batch

    design, vp, net, _ = setup
    wpp = world_plant_params(vp, net, design)
    q = np.roll(Rotation.from_euler("ZYX", [np.radians(8.0), 0.0, 0.0]).as_quat(), 1)
    x0 = world_state(rest_state(vp, position=np.array([1.0, 0.0, AXIS_Z]), attitude=q), wpp)
    wiring = {"plant.throttle": "inputs.throttle", "plant.wrench": "inputs.wrench"}

    def system(**kw):
        return System([Inputs("inputs"), WorldPlantBlock("plant", **kw)], wiring, 1e-3)

    def inputs(throttle):
        return {"throttle": np.full(4, throttle), "wrench": np.zeros(6)}

    runs = {}
    for name, kw in (("exact", dict(exact_query=True)), ("branch_free", dict(branch_free=True)), ("cached", {})):
        runs[name] = simulate(system(**kw), {"inputs": inputs(0.25), "plant": wpp}, DURATION, jax.random.key(0),
                              log_every=1, initial_states={"plant": x0}).signals
    assert runs["exact"]["plant.penetration"].max() > 1e-4  # it does strike the wall (0.4 mm)
    # the linearised stages (both modes) against the exact query: 3.5 µm after the strike
    np.testing.assert_allclose(runs["branch_free"]["plant.position"], runs["exact"]["plant.position"], atol=1e-5)
    np.testing.assert_allclose(runs["branch_free"]["plant.penetration"], runs["exact"]["plant.penetration"], atol=2e-6)
    # and the cached plant of a single run does the same (it refreshes every tick near the wall)
    np.testing.assert_allclose(runs["branch_free"]["plant.position"], runs["cached"]["plant.position"], atol=1e-12)

    both = {"inputs": {"throttle": np.stack([np.full(4, 0.25), np.zeros(4)]), "wrench": np.zeros((2, 6))},
            "plant": jax.tree_util.tree_map(lambda a: np.stack([np.asarray(a)] * 2), wpp)}
    batch = simulate_batch(system(branch_free=True), both, DURATION, jax.random.split(jax.random.key(0), 2),
                           log_every=1, initial_states={"plant": jax.tree_util.tree_map(lambda a: np.stack([np.asarray(a)] * 2), x0)})
    # equal to rounding: the vmapped program is compiled (vectorised) differently
    for key in ("plant.position", "plant.penetration", "plant.contact_count"):
        np.testing.assert_allclose(batch.signals[key][0], runs["branch_free"][key], rtol=0, atol=1e-12, err_msg=key)
    assert batch.signals["plant.contact_count"][1].max() == 0
