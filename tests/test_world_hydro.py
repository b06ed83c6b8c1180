"""In-pipe hydrodynamics against independent truth.

Truth used: the thesis' two drag points (§5.3.1); the projected area of a dense spheroid surface
sampling (scipy ConvexHull); the 1/7-power law integrated with scipy quad; Galilean invariance
(a body moving with the water feels no hydrodynamic force; a body at rest in a stream feels what
it would moving through still water); sign conventions written out by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation

import mauv  # noqa: F401  (float64)
from mauv.vehicle.damping import damping_force, lift_forces
from mauv.vehicle.rigid_body import coriolis_force
from mauv.world import hull as H
from mauv.world import hydro as Y

A, B, R = 0.085, 0.060, 0.080


@pytest.fixture(scope="module")
def hp():
    return Y.hydro_params(A, B)


def test_calibration_reproduces_the_thesis_points(hp):
    beta0 = Y.blockage_ratio(A, B, 1.0, R)
    assert beta0 == pytest.approx(0.5625)
    assert Y.drag_factor(hp, beta0, 2.0) == pytest.approx(1.70, rel=1e-12)
    assert Y.drag_factor(hp, beta0, 0.125) == pytest.approx(2.30, rel=1e-12)
    assert Y.drag_factor(hp, beta0, -0.125) == pytest.approx(2.30, rel=1e-12)  # even in the speed
    w1, s = Y.calibrate_blockage_weight()
    assert s == pytest.approx(math.log(1.3 / 0.7) / math.log(16.0))
    assert (w1, s) == pytest.approx((0.1934, 0.2233), abs=1e-4)


def test_drag_factor_trends(hp):
    u = np.linspace(0.125, 4.0, 50)
    f = Y.drag_factor(hp, 0.5625, u)
    assert np.all(np.diff(f) < 0)  # the increase falls with speed (thesis §5.3.1)
    betas = np.linspace(0.0, 0.9, 30)
    fb = Y.drag_factor(hp, betas, 0.5)
    assert fb[0] == 1.0 and np.all(np.diff(fb) > 0)
    # held outside the CFD range
    assert Y.drag_factor(hp, 0.5625, 0.01) == Y.drag_factor(hp, 0.5625, 0.125)
    assert Y.drag_factor(hp, 0.5625, 9.0) == Y.drag_factor(hp, 0.5625, 4.0)


@pytest.mark.parametrize("psi_deg", [0.0, 10.0, 30.0, 60.0, 90.0])
def test_frontal_area_against_projected_surface(psi_deg):
    pts = H.spheroid_surface_points(A, B, 361, 360)
    psi = math.radians(psi_deg)
    # projection along t = [cos ψ, 0, sin ψ] (at ψ from body x) onto the plane spanned by e1, e2
    e1 = np.array([-math.sin(psi), 0.0, math.cos(psi)])
    e2 = np.array([0.0, 1.0, 0.0])
    proj = np.stack([pts @ e1, pts @ e2], 1)
    area = ConvexHull(proj).volume  # 2-D hull: .volume is the area
    # an inscribed 360-gon has 1 − (2π/360)²/6 = 1 − 5e-5 of the area
    assert Y.frontal_area(A, B, math.cos(psi)) == pytest.approx(area, rel=1e-4)


def test_one_seventh_power_law_mean_over_max():
    mean_over_max = 2.0 * quad(lambda r: (1 - r) ** (1 / 7) * r, 0, 1)[0]
    assert mean_over_max == pytest.approx(49 / 60, rel=1e-12)
    # the profile's area mean over the pipe is U_mean
    u_mean = 0.3
    avg = 2.0 / R**2 * quad(lambda r: float(Y.flow_profile(u_mean, r, R)) * r, 0, R)[0]
    assert avg == pytest.approx(u_mean, rel=1e-10)
    assert Y.flow_profile(u_mean, 0.0, R) == pytest.approx(u_mean * 60 / 49)
    assert Y.flow_profile(u_mean, R, R) == 0.0


def _open_water(vp, nu):
    """The plant's own open-water hydrodynamic terms (what hydro_wrench corrects)."""
    return lift_forces(vp.lift_matrix, nu) - coriolis_force(vp.m_a, nu) - damping_force(vp.d_lin, vp.d_quad, nu)


def test_moving_with_the_water_feels_no_hydrodynamic_force(r1_params):
    vp = r1_params
    hp = Y.hydro_params(A, B, in_pipe=True, flow=True)
    rng = np.random.default_rng(0)
    for _ in range(10):
        rot = Rotation.random(random_state=rng)
        q = np.roll(rot.as_quat(), 1)
        t = np.array([1.0, 0.0, 0.0])
        u_mean = rng.uniform(-0.5, 0.5)
        u = float(Y.flow_profile(u_mean, 0.0, R))
        nu = np.concatenate([rot.as_matrix().T @ (u * t), np.zeros(3)])
        w, info = Y.hydro_wrench(hp, vp, q, nu, t, R, np.zeros(3), u_mean)
        total = w + _open_water(vp, nu)
        assert total == pytest.approx(np.zeros(6), abs=1e-12)
        assert info["flow_velocity"] == pytest.approx(u * t)


def test_at_rest_in_a_stream_equals_moving_through_still_water(r1_params):
    """Galilean invariance (ω = 0, in-pipe terms off): flow U on a body at rest ≡ body at −U in still water."""
    vp = r1_params
    hp_flow = Y.hydro_params(A, B, in_pipe=False, flow=True)
    rng = np.random.default_rng(1)
    for _ in range(10):
        rot = Rotation.random(random_state=rng)
        q = np.roll(rot.as_quat(), 1)
        t = Rotation.random(random_state=rng).apply([1.0, 0.0, 0.0])
        u = float(Y.flow_profile(0.4, 0.01, R))
        w, _ = Y.hydro_wrench(hp_flow, vp, q, np.zeros(6), t, R, np.array([0.0, 0.0, 0.0]) + 0.01 * np.cross(t, [0, 0, 1.0]) / np.linalg.norm(np.cross(t, [0, 0, 1.0])), 0.4)
        nu_equiv = np.concatenate([rot.as_matrix().T @ (-u * t), np.zeros(3)])
        assert w == pytest.approx(_open_water(vp, nu_equiv), abs=1e-12)


def test_in_pipe_surge_drag_is_the_calibrated_multiple(r1_params, hp):
    vp = r1_params
    hp = Y.hydro_params(A, B, in_pipe=True, flow=False)
    for u in (0.125, 0.5, 2.0):
        nu = np.array([u, 0, 0, 0, 0, 0.0])
        w, info = Y.hydro_wrench(hp, vp, np.array([1.0, 0, 0, 0]), nu, np.array([1.0, 0, 0]), R, np.zeros(3), 0.0)
        f = float(Y.drag_factor(hp, 0.5625, u))
        d_open = vp.d_lin[0] * u + vp.d_quad[0] * u * u
        assert w[0] == pytest.approx(-(f - 1.0) * d_open, rel=1e-12)
        assert w[1:] == pytest.approx(np.zeros(5), abs=1e-15)
        assert info["drag_factor"] == pytest.approx(f)
    # the thesis numbers: total in-pipe drag = 1.7× and 2.3× the open-water drag
    nu = np.array([2.0, 0, 0, 0, 0, 0.0])
    w, _ = Y.hydro_wrench(hp, vp, np.array([1.0, 0, 0, 0]), nu, np.array([1.0, 0, 0]), R, np.zeros(3), 0.0)
    total = -damping_force(vp.d_lin, vp.d_quad, nu)[0] + w[0]
    assert total / -damping_force(vp.d_lin, vp.d_quad, nu)[0] == pytest.approx(1.70)


def test_blockage_grows_with_pitch_and_yaw(r1_params):
    vp = r1_params
    hp = Y.hydro_params(A, B, in_pipe=True, flow=False)
    t = np.array([1.0, 0, 0])
    factors = []
    for ang in (0.0, 5.0, 10.0, 15.0):
        for axis in ("y", "z"):  # pitch, yaw
            q = np.roll(Rotation.from_euler(axis, ang, degrees=True).as_quat(), 1)
            nu = np.concatenate([Rotation.from_quat(np.roll(q, -1)).as_matrix().T @ (0.5 * t), np.zeros(3)])
            _, info = Y.hydro_wrench(hp, vp, q, nu, t, R, np.zeros(3), 0.0)
            beta = Y.blockage_ratio(A, B, math.cos(math.radians(ang)), R)
            assert info["blockage"] == pytest.approx(beta)
            factors.append(float(info["drag_factor"]))
    assert np.all(np.diff(factors[::2]) > 0) and np.all(np.diff(factors[1::2]) > 0)


def test_lateral_forces_push_towards_the_wall(r1_params):
    vp = r1_params
    hp = Y.hydro_params(A, B, in_pipe=True, flow=False)
    t = np.array([1.0, 0.0, 0.0])
    level = np.array([1.0, 0, 0, 0])
    # eccentric (10 mm to starboard/east), level, moving forward: pushed further east
    nu = np.array([0.5, 0, 0, 0, 0, 0.0])
    _, info = Y.hydro_wrench(hp, vp, level, nu, t, R, np.array([0.0, 0.01, 0.0]), 0.0)
    lat = info["lateral_force"]
    assert lat[1] > 0 and abs(lat[0]) < 1e-15 and abs(lat[2]) < 1e-15
    q_dyn_a0 = 0.5 * vp.rho * math.pi * B * B * 0.25
    assert lat[1] == pytest.approx(Y.ECCENTRICITY_COEFFICIENT * q_dyn_a0 * 0.01 / (R - B))
    # centred and aligned: none
    _, info = Y.hydro_wrench(hp, vp, level, nu, t, R, np.zeros(3), 0.0)
    assert info["lateral_force"] == pytest.approx(np.zeros(3), abs=1e-15)
    # nose up 8° (positive pitch), moving forward along the pipe: pushed up (−z NED), where the nose points
    rot = Rotation.from_euler("y", 8.0, degrees=True)
    q = np.roll(rot.as_quat(), 1)
    for sign, expect in ((1.0, -1.0), (-1.0, 1.0)):  # in reverse the leading end is the tail: pushed down
        nu = np.concatenate([rot.as_matrix().T @ (sign * 0.5 * t), np.zeros(3)])
        w, info = Y.hydro_wrench(hp, vp, q, nu, t, R, np.zeros(3), 0.0)
        assert np.sign(info["lateral_force"][2]) == expect
        assert abs(info["lateral_force"][2]) > 0.01
    # no lateral force at rest
    _, info = Y.hydro_wrench(hp, vp, q, np.zeros(6), t, R, np.array([0.0, 0.01, 0.0]), 0.0)
    assert info["lateral_force"] == pytest.approx(np.zeros(3), abs=1e-15)


def test_in_pipe_switch_off_gives_open_water(r1_params):
    vp = r1_params
    hp = Y.hydro_params(A, B, in_pipe=False, flow=False)
    nu = np.array([0.5, 0.1, -0.05, 0.2, 0.1, -0.3])
    w, info = Y.hydro_wrench(hp, vp, np.array([1.0, 0, 0, 0]), nu, np.array([1.0, 0, 0]), R, np.array([0, 0.01, 0.0]), 0.3)
    assert w == pytest.approx(np.zeros(6), abs=1e-15)
    assert info["drag_factor"] == 1.0
