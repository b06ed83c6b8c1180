"""Hull spheres and wall contact against independent truth.

Truth used: dense sampling of the spheroid surface in an analytic round pipe (hull spheres);
the exact Hunt–Crossley restitution relation (Marhefka & Orin 1999) solved with scipy's brentq and
an impact integrated with scipy's adaptive solve_ivp (restitution); rigid-body kinematics written
out with scipy's Rotation (contact wrench); Reissner's shell formula evaluated by hand (stiffness).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

import mauv  # noqa: F401  (float64)
from mauv.core.integrators import rk4_step
from mauv.io.config import ConfigError
from mauv.vehicle.design import load_design
from mauv.vehicle.plant import mass_matrix
from mauv.world import contact as C
from mauv.world import hull as H

A, B = 0.085, 0.060  # R1 hull semi-axes (m)


# ----------------------------------------------------------------------------- hull spheres


def test_hull_spheres_are_inscribed_and_tangent():
    centres, radii = H.hull_spheres(A, B, 5)
    assert centres.shape == (5, 3) and radii.shape == (5,)
    # every sphere's surface lies inside the spheroid, and touches it (max of the implicit function = 1)
    u = np.random.default_rng(0).normal(size=(20000, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    for c, r in zip(centres, radii):
        p = c + r * u
        f = (p[:, 0] / A) ** 2 + (p[:, 1] ** 2 + p[:, 2] ** 2) / B**2
        assert f.max() <= 1.0 + 1e-9
        assert f.max() > 1.0 - 2e-3
    # end spheres are the osculating spheres of the tips: they reach x = ±a
    assert centres[-1, 0] + radii[-1] == pytest.approx(A, abs=1e-12)
    assert radii[-1] == pytest.approx(B * B / A)


def _pipe_clearance_dense(points_body, rot, origin, pipe_radius):
    """R − max distance of the rotated surface points from a pipe along NED x through the origin."""
    p = origin + points_body @ rot.as_matrix().T
    return pipe_radius - np.max(np.hypot(p[:, 1], p[:, 2]))


def _pipe_clearance_spheres(centres, radii, rot, origin, pipe_radius):
    c = origin + centres @ rot.as_matrix().T
    return np.min(pipe_radius - np.hypot(c[:, 1], c[:, 2]) - radii)


def test_hull_sphere_clearance_error_bound_against_dense_surface_sampling():
    centres, radii = H.hull_spheres(A, B, 5)
    bound = H.max_support_gap(A, B, centres, radii)
    assert 1.5e-3 < bound < 1.7e-3  # documented: 1.61 mm for R1 with n = 5
    surface = H.spheroid_surface_points(A, B, 241, 240)
    rng = np.random.default_rng(1)
    errors = []
    for _ in range(150):
        rot = Rotation.from_euler("ZYX", [rng.uniform(-np.pi, np.pi), rng.uniform(-1.2, 1.2), rng.uniform(-np.pi, np.pi)])
        origin = np.array([0.0, *rng.uniform(-0.01, 0.01, 2)])
        true = _pipe_clearance_dense(surface, rot, origin, 0.08)
        approx = _pipe_clearance_spheres(centres, radii, rot, origin, 0.08)
        errors.append(approx - true)
    errors = np.asarray(errors)
    # spheres inside the hull: they never under-estimate the clearance; the over-estimate is bounded
    assert errors.min() > -2e-6  # the dense grid's own sampling error
    assert errors.max() <= bound + 2e-6
    # level vehicle: exact (radial direction is a tangency direction)
    level = _pipe_clearance_spheres(centres, radii, Rotation.identity(), np.zeros(3), 0.08)
    assert level == pytest.approx(0.02, abs=1e-12)


def test_support_gap_is_documented_and_shrinks_with_more_spheres():
    gaps = [H.max_support_gap(A, B, *H.hull_spheres(A, B, n)) for n in (3, 5, 7, 9)]
    assert all(g1 > g2 for g1, g2 in zip(gaps, gaps[1:]))
    c, r = H.hull_spheres(A, B, 5)
    tilt = np.radians([0.0, 5.0, 10.0, 20.0])
    assert H.support_gap(A, B, c, r, np.pi / 2 - tilt) == pytest.approx([0.0, 0.23e-3, 0.90e-3, 0.03e-3], abs=0.01e-3)


def test_appendage_spheres_cover_r1_ducts_and_fins():
    design = load_design("r1")
    c, r = H.appendage_spheres(design)
    # 4 ducts × 2 + 4 fins × 2
    assert c.shape == (16, 3)
    radial_reach = np.hypot(c[:, 1], c[:, 2]) + r
    # the design envelope (design.envelope without margin): ducts 40 + 17 = 57 mm, fins 40 + 20 = 60 mm
    assert radial_reach[:8] == pytest.approx(np.full(8, 0.057))
    assert radial_reach[8:] == pytest.approx(np.full(8, 0.060))
    # ducts span x = −100 ± 15 mm; spheres at ±L/4 reach x = −100 ∓ (7.5 + 17) mm
    assert c[:8, 0].min() == pytest.approx(-0.1075) and c[:8, 0].max() == pytest.approx(-0.0925)


# ----------------------------------------------------------------------------- materials


def test_materials_file_loads_and_bad_values_name_file_and_key(tmp_path):
    mats = C.load_materials()
    assert set(mats.material) >= {"pla", "urethane"}
    bad = tmp_path / "m.toml"
    text = C.materials_path().read_text().replace("friction_coefficient = 0.3 ", "friction_coefficient = -0.3 ")
    bad.write_text(text)
    with pytest.raises(ConfigError) as err:
        C.load_materials(bad)
    msg = str(err.value)
    assert str(bad) in msg and "material.pla.friction_coefficient" in msg and "-0.3" in msg and ">= 0" in msg
    with pytest.raises(ConfigError, match="unknown material; allowed: pla, urethane"):
        C.material_preset("steel", mats)


def test_physical_stiffness_formulas_and_the_1khz_cap():
    mats = C.load_materials()
    pla, ure, wall = mats.material["pla"], mats.material["urethane"], mats.wall
    k, n = C.physical_stiffness(pla, wall)
    # Reissner, by hand: 4 E t² / (√(3(1−ν²)) R)
    assert n == 1.0
    assert k == pytest.approx(4 * 3.5e9 * 0.005**2 / (math.sqrt(3 * (1 - 0.36**2)) * 0.085))
    k_u, n_u = C.physical_stiffness(ure, wall)
    e_star = 1 / ((1 - 0.49**2) / 9.4e6 + (1 - 0.38**2) / 3.0e9)
    assert n_u == 1.5 and k_u == pytest.approx(4 / 3 * e_star * math.sqrt(0.085))

    design = load_design("r1")
    from mauv.vehicle.design import build_params

    vp = build_params(design)
    centres, radii = H.vehicle_spheres(design)
    m_eff = C.effective_masses(mass_matrix(vp), centres)
    # the effective mass along any direction is at most the translational mass + added mass
    assert np.all(m_eff <= vp.mass + vp.m_a[2, 2] + 1e-12) and np.all(m_eff > 0.1)
    m_min = m_eff.min()
    # the docstring's claim: the real PLA shell would be beyond RK4's stability limit at 1 ms
    assert C.linearised_frequency(k, 1.0, m_min, 0.5) * 1e-3 > 2.83
    cp = C.contact_params("pla", mass_matrix(vp), centres, radii, dt=1e-3)
    w_dt = C.linearised_frequency(float(cp.stiffness), 1.0, m_min, 0.5) * 1e-3
    assert w_dt == pytest.approx(0.5, rel=1e-9)
    cpu = C.contact_params("urethane", mass_matrix(vp), centres, radii, dt=1e-3)
    assert C.linearised_frequency(float(cpu.stiffness), 1.5, m_min, 0.5) * 1e-3 <= 0.5 + 1e-9
    assert float(cp.impact_scale) == pytest.approx(math.sqrt(k / float(cp.stiffness)))


# ----------------------------------------------------------------------------- restitution


def _hc_g(v, c):
    return v - math.log1p(c * v) / c


def _hc_exit_speed(alpha, v_in):
    """The exact relation g(v_in) = g(−v_out), c = 3/2 α, solved with brentq."""
    c = 1.5 * alpha
    hi = min(v_in, 1.0 / c) * (1 - 1e-12)
    return brentq(lambda v: _hc_g(-v, c) - _hc_g(v_in, c), 1e-12, hi, xtol=1e-14)


def _params(k, n, alpha):
    f = lambda v: np.asarray(v, float)  # noqa: E731
    return C.ContactParams(
        stiffness=f(k), exponent=f(n), alpha=f(alpha), friction=f(0.3), friction_velocity=f(0.01),
        dt=f(1e-3), sphere_mass=f([1.0]), tunnel_depth=f([1.0]), physical_stiffness=f(k), impact_scale=f(1.0),
    )


def _impact_ivp(cp, mass, v_in):
    """Point mass hitting the wall at v_in, integrated by scipy (adaptive, tight): the exit speed."""

    def rhs(t, y):
        delta, ddot = y
        return [ddot, -float(C.normal_force(cp, np.asarray(delta), np.asarray(ddot))) / mass]

    def leave(t, y):
        return y[0]

    leave.terminal, leave.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 1.0), [0.0, v_in], events=leave, rtol=1e-11, atol=1e-14, max_step=1e-4,
                    first_step=1e-7)
    # the event at t = 0 (δ = 0 going up) is not a crossing from above; take the one with t > 0
    t_ev = [t for t in sol.t_events[0] if t > 1e-6]
    assert t_ev
    return -sol.y_events[0][-1][1]


@pytest.mark.parametrize("k,n,alpha,v_in", [(7.5e4, 1.0, 1.2, 0.3), (2e6, 1.5, 0.5, 0.8), (1e5, 1.0, 4.0, 0.2)])
def test_impact_restitution_matches_hunt_crossley_relation(k, n, alpha, v_in):
    cp = _params(k, n, alpha)
    v_out = _impact_ivp(cp, 0.7, v_in)
    assert v_out == pytest.approx(_hc_exit_speed(alpha, v_in), rel=1e-6)
    assert v_out / v_in == pytest.approx(C.restitution_from_alpha(alpha, v_in), rel=1e-9)
    # Hunt & Crossley's small-damping result e ≈ 1 − α v_in, to O((α v)²)
    e = v_out / v_in
    assert abs(e - (1 - alpha * v_in)) < (alpha * v_in) ** 2


def test_alpha_from_restitution_round_trip_and_presets():
    for e, v in [(0.5, 0.3), (0.3, 0.3), (0.9, 1.0), (0.05, 0.2)]:
        alpha = C.hunt_crossley_alpha(e, v)
        assert C.restitution_from_alpha(alpha, v) == pytest.approx(e, rel=1e-9)
        assert _hc_exit_speed(alpha, v) / v == pytest.approx(e, rel=1e-8)


def test_rk4_at_1khz_with_the_capped_stiffness_keeps_the_restitution():
    """The cap's purpose: at the reference impact the 1 kHz RK4 reproduces the exact restitution."""
    from mauv.vehicle.design import build_params

    design = load_design("r1")
    vp = build_params(design)
    centres, radii = H.vehicle_spheres(design)
    cp = C.contact_params("pla", mass_matrix(vp), centres, radii, dt=1e-3)
    m = float(np.min(cp.sphere_mass))
    v_in = 0.5

    def deriv(y):
        return np.array([y[1], -float(C.normal_force(cp, y[0], y[1])) / m]), None

    x = rk4_step(deriv, np.array([1e-12, v_in]), 1e-3)[0]
    for _ in range(200):
        x_new = rk4_step(deriv, x, 1e-3)[0]
        if x_new[0] <= 0.0:
            # interpolate the exit speed at δ = 0 (linear in the last step)
            w = x[0] / (x[0] - x_new[0])
            v_out = -(x[1] + w * (x_new[1] - x[1]))
            break
        x = x_new
    e_exact = C.restitution_from_alpha(float(cp.alpha), v_in)
    assert v_out / v_in == pytest.approx(e_exact, rel=0.01)  # measured: 0.2 %


# ----------------------------------------------------------------------------- forces


def test_normal_force_has_no_tension_and_vanishes_out_of_contact():
    cp = _params(1e5, 1.0, 2.0)
    assert float(C.normal_force(cp, np.asarray(-1e-3), np.asarray(0.0))) == 0.0
    # fast separation: 1 + 1.5 α δ̇ < 0 would pull; clipped at zero
    assert float(C.normal_force(cp, np.asarray(1e-3), np.asarray(-1.0))) == 0.0
    assert float(C.normal_force(cp, np.asarray(1e-3), np.asarray(0.1))) == pytest.approx(1e5 * 1e-3 * (1 + 0.3))


def test_friction_opposes_slip_and_is_bounded_by_mu_fn():
    cp = _params(1e5, 1.0, 2.0)
    rng = np.random.default_rng(3)
    for _ in range(50):
        v = rng.normal(size=3) * 10 ** rng.uniform(-4, 0)
        fn = 10 ** rng.uniform(-2, 2)
        f = C.friction_force(cp, np.asarray(fn), v, np.asarray(1.0))
        assert np.linalg.norm(f) <= 0.3 * fn * (1 + 1e-12)
        assert np.dot(f, v) / (np.linalg.norm(f) * np.linalg.norm(v)) == pytest.approx(-1.0)
    # full sliding: μ F_n; at zero slip: zero
    f = C.friction_force(cp, np.asarray(2.0), np.array([1.0, 0.0, 0.0]), np.asarray(1.0))
    assert f == pytest.approx([-0.6, 0.0, 0.0], rel=1e-9)
    assert np.all(C.friction_force(cp, np.asarray(2.0), np.zeros(3), np.asarray(1.0)) == 0.0)
    # the stability regularisation: v_ε grows with μ F_n dt / m (here 0.3·100·1e-3/0.1 = 0.3 m/s)
    f_slow = C.friction_force(cp, np.asarray(100.0), np.array([0.01, 0.0, 0.0]), np.asarray(0.1))
    v_eps = math.hypot(0.01, 0.3)
    assert f_slow[0] == pytest.approx(-30.0 * math.tanh(0.01 / v_eps), rel=1e-9)


def test_contact_wrench_against_independent_kinematics():
    rng = np.random.default_rng(4)
    centres, radii = H.hull_spheres(A, B, 5)
    f = lambda v: np.asarray(v, float)  # noqa: E731
    cp = C.ContactParams(
        stiffness=f(8e4), exponent=f(1.0), alpha=f(1.5), friction=f(0.3), friction_velocity=f(0.01),
        dt=f(1e-3), sphere_mass=f(np.full(5, 0.8)), tunnel_depth=f(0.8 * radii), physical_stiffness=f(8e4),
        impact_scale=f(1.0),
    )
    for _ in range(20):
        rot = Rotation.random(random_state=rng)
        q = np.roll(rot.as_quat(), 1)  # scipy is scalar-last
        nu = rng.normal(size=6) * [0.3, 0.3, 0.3, 1.0, 1.0, 1.0]
        clearance = radii - rng.uniform(-2e-3, 2e-3, 5)  # some in contact, some not
        normal = rng.normal(size=(5, 3))
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        wrench, info = C.contact_wrench(cp, q, nu, centres, radii, clearance, normal)
        Rm = rot.as_matrix()
        force_total = np.zeros(3)
        moment_total = np.zeros(3)
        for i in range(5):
            delta = radii[i] - clearance[i]
            n_b = Rm.T @ normal[i]
            r_c = centres[i] + radii[i] * n_b
            v_centre = Rm @ (nu[:3] + np.cross(nu[3:], centres[i]))
            ddot = normal[i] @ v_centre
            fn = max(0.0, 8e4 * delta * (1 + 1.5 * 1.5 * ddot)) if delta > 0 else 0.0
            assert info["normal_force"][i] == pytest.approx(fn, abs=1e-12)
            # normal part of the force is −F_n n, friction tangential
            fi = info["force"][i]
            assert fi @ normal[i] == pytest.approx(-fn, abs=1e-12)
            fb = Rm.T @ fi
            force_total += fb
            moment_total += np.cross(r_c, fb)
        assert wrench[:3] == pytest.approx(force_total, abs=1e-12)
        assert wrench[3:] == pytest.approx(moment_total, abs=1e-12)


# ----------------------------------------------------------------------------- events


def test_contact_events_read_back_the_monitor_signals():
    t = np.arange(10) * 0.02
    sig = {
        "plant.contact_count": np.array([0, 0, 1, 1, 1, 3, 3, 3, 3, 3], float),
        "plant.event_start": np.array([0, 0, 0.031, 0.031, 0.031, 0.095, 0.095, 0.095, 0.095, 0.095]),
        "plant.event_end": np.array([0, 0, 0.04, 0.05, 0.05, 0.1, 0.12, 0.12, 0.12, 0.12]),
        "plant.event_penetration": np.array([0, 0, 1e-4, 3e-4, 3e-4, 2e-4, 5e-4, 5e-4, 5e-4, 5e-4]),
        "plant.event_acceleration": np.array([0, 0, 5, 9, 9, 3, 7, 7, 7, 7.0]),
        "plant.event_base_acceleration": np.full(10, 1.0),
        "plant.event_location": np.tile([1.0, 0.0, 1.08], (10, 1)),
        "plant.event_primitive": np.zeros(10),
        "plant.impact_scale": np.full(10, 4.0),
    }
    ev = C.contact_events(t, sig)
    assert [e.index for e in ev] == [1, 3]
    assert ev[0].t_start == 0.031 and ev[0].t_end == 0.05 and ev[0].max_penetration == 3e-4
    assert ev[0].peak_acceleration == 9 and ev[0].peak_acceleration_physical == pytest.approx(1 + 8 * 4)
    assert ev[1].merged == 1 and ev[1].max_penetration == 5e-4
    assert ev[0].as_dict()["location"] == (1.0, 0.0, 1.08)
