"""Mission metrics (Table 3.3 sheet) against hand-computed synthetic logs with analytic answers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.integrate import quad

from mauv.core import quaternion as quat
from mauv.mission.metrics import (
    acceptance,
    batch_summary,
    cross_section_frame,
    mission_metrics,
    spec_sheet,
)
from mauv.world.contact import ContactEvent

DT = 0.02
V = 0.4  # cruise speed, m/s
DEPTH = 0.5


def base_log(n: int, v: float = V) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """A vehicle on the centerline of a straight north-going pipe at constant speed, attitude on its
    set-point, 2 A at a constant 12 V, guidance cruising; tests override pieces."""
    t = np.arange(n) * DT
    centre = np.stack([v * t, np.zeros(n), np.full(n, DEPTH)], 1)
    north = np.tile([1.0, 0.0, 0.0], (n, 1))
    ident = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    vel = np.zeros((n, 6))
    vel[:, 0] = v
    sig = {
        "plant.position": centre.copy(),
        "plant.attitude": ident.copy(),
        "plant.velocity": vel,
        "plant.battery_voltage": np.full(n, 12.0),
        "plant.battery_current": np.full(n, 2.0),
        "plant.battery_charge": 2.0 * t,
        "plant.battery_soc": 1.0 - 1e-4 * t,
        "plant.motor_current": np.full((n, 4), 0.4),
        "plant.clearance": np.full(n, 0.02),
        "plant.contact": np.zeros(n),
        "plant.radial_offset": np.zeros(n),
        "plant.centerline": centre.copy(),
        "plant.tangent": north.copy(),
        "guidance.attitude_setpoint": ident.copy(),
        "guidance.surge_setpoint": np.full(n, v),
        "guidance.speed_limit": np.full(n, v),
        "guidance.reference_position": centre.copy(),
        "guidance.reference_tangent": north.copy(),
        "guidance.phase": np.zeros(n),
        "guidance.done": np.zeros(n),
    }
    return t, sig


def metrics(t, sig, **kw):
    kw.setdefault("route_length", 10.0)
    kw.setdefault("reference_speed_nominal", V)
    return mission_metrics(t, sig, **kw)


def test_sinusoidal_radial_offset_gives_known_rms_max_and_path_length():
    a, period, n = 0.006, 4.0, 1600  # 8 whole periods of 200 samples, peaks on samples
    t, sig = base_log(n)
    r = a * np.sin(2 * np.pi * t / period)
    sig["plant.position"][:, 1] = r
    sig["plant.radial_offset"] = np.abs(r)
    m = metrics(t, sig)
    assert m["radial_error_rms_mm"] == pytest.approx(1e3 * a / math.sqrt(2), rel=1e-12)
    assert m["radial_error_max_mm"] == pytest.approx(1e3 * a, rel=1e-12)
    assert m["radial_bias_mm"] == pytest.approx(0.0, abs=1e-9)
    # path length of p(t) = (V t, a sin ωt): ∫ sqrt(V² + (a ω cos ωt)²) dt
    w = 2 * np.pi / period
    exact, _ = quad(lambda x: math.hypot(V, a * w * math.cos(w * x)), 0.0, t[-1], limit=200)
    assert m["distance_travelled_m"] == pytest.approx(exact, rel=1e-6)
    assert m["distance_over_route"] == pytest.approx(exact / 10.0, rel=1e-6)
    # on the centerline in the other axes: no axial or attitude error
    assert m["axial_error_max_mm"] == pytest.approx(0.0, abs=1e-9)
    assert m["attitude_yaw_error_max_deg"] == pytest.approx(0.0, abs=1e-9)


def test_radial_path_error_is_measured_from_the_reference_line_not_the_centre():
    """A reference line 9 mm east of the centerline (a bend line) with the vehicle 6 mm east and
    its reference station 5 mm behind: 6 mm from the centre, 3 mm from the path, and the
    along-track lag counted as axial error only."""
    n = 100
    t, sig = base_log(n)
    east = np.array([0.0, 1.0, 0.0])
    sig["plant.position"] = sig["plant.centerline"] + 0.006 * east
    sig["plant.radial_offset"] = np.full(n, 0.006)
    sig["guidance.reference_position"] = sig["plant.centerline"] + 0.009 * east - [0.005, 0.0, 0.0]
    sig["plant.position"][40] += 0.004 * east  # one sample 10 mm off the centre, 1 mm beyond the path
    sig["plant.radial_offset"][40] = 0.010
    m = metrics(t, sig)
    assert m["radial_error_max_mm"] == pytest.approx(10.0, rel=1e-12)
    assert m["radial_path_error_max_mm"] == pytest.approx(3.0, rel=1e-9)
    expected = math.sqrt(((n - 1) * 3.0 ** 2 + 1.0 ** 2) / n)
    assert m["radial_path_error_rms_mm"] == pytest.approx(expected, rel=1e-9)
    assert m["axial_error_mean_mm"] == pytest.approx(5.0, rel=1e-9)
    row = next(r for r in spec_sheet(m) if r["specification"].startswith("Radial error from the reference path"))
    assert row["measured"].startswith("2.99 / 3")


@pytest.mark.parametrize(
    "tangent, offset, azimuth",
    [
        ([1, 0, 0], [0, 0, -1], 0.0),     # crown of a north-going pipe
        ([1, 0, 0], [0, 1, 0], 90.0),     # east = right-hand side looking north
        ([1, 0, 0], [0, 0, 1], 180.0),    # invert
        ([1, 0, 0], [0, -1, 0], -90.0),   # west = left
        ([0, 1, 0], [-1, 0, 0], 90.0),    # heading east, the right-hand side is south
        ([0, 0, 1], [1, 0, 0], 0.0),      # vertical pipe going down: reference north
        ([0, 0, 1], [0, 1, 0], 90.0),     # ... and east is at +90° (t × e1 = down × north = east)
        ([np.cos(0.3), 0, np.sin(0.3)], [np.sin(0.3), 0, -np.cos(0.3)], 0.0),  # pitched pipe: crown ⟂ axis
    ],
)
def test_offset_azimuth_convention(tangent, offset, azimuth):
    n, c = 50, 0.004
    t, sig = base_log(n)
    tan = np.asarray(tangent, float) / np.linalg.norm(tangent)
    centre = sig["plant.centerline"]
    sig["plant.tangent"] = np.tile(tan, (n, 1))
    sig["guidance.reference_tangent"] = np.tile(tan, (n, 1))
    sig["plant.position"] = centre + c * np.asarray(offset, float)
    sig["plant.radial_offset"] = np.full(n, c)
    sig["plant.radial_offset"][7] = 1.5 * c  # the largest sample
    sig["plant.position"][7] = centre[7] + 1.5 * c * np.asarray(offset, float)
    m = metrics(t, sig)
    wrap = lambda x: (x + 180.0) % 360.0 - 180.0  # noqa: E731  (±180 are the same azimuth)
    assert wrap(m["radial_error_azimuth_at_max_deg"] - azimuth) == pytest.approx(0.0, abs=1e-9)
    assert wrap(m["radial_bias_azimuth_deg"] - azimuth) == pytest.approx(0.0, abs=1e-9)
    assert m["radial_bias_mm"] == pytest.approx(1e3 * c * (n + 0.5) / n, rel=1e-12)
    e1, e2 = cross_section_frame(tan)
    assert np.dot(e1, tan) == pytest.approx(0.0, abs=1e-12) and np.dot(e2, tan) == pytest.approx(0.0, abs=1e-12)
    assert np.dot(np.cross(e1, e2), tan) == pytest.approx(1.0)  # (e1, e2, t) right-handed


def test_azimuth_is_relative_to_the_direction_of_travel():
    n, c = 40, 0.004
    t, sig = base_log(n)
    sig["plant.position"] = sig["plant.centerline"] + [0.0, c, 0.0]  # east of a north-going route
    sig["plant.radial_offset"] = np.full(n, c)
    sig["plant.tangent"] = np.tile([-1.0, 0.0, 0.0], (n, 1))  # the wall primitive runs south
    assert metrics(t, sig)["radial_bias_azimuth_deg"] == pytest.approx(90.0)  # right of travel
    sig["guidance.reference_tangent"] = np.tile([-1.0, 0.0, 0.0], (n, 1))  # travelling south
    assert metrics(t, sig)["radial_bias_azimuth_deg"] == pytest.approx(-90.0)


def test_axial_error_is_arc_length_difference_on_straight_and_to_first_order_in_a_bend():
    b, n = 0.008, 1000  # 20 s, cos with a 2 s period: 10 whole periods
    t, sig = base_log(n)
    delta = b * np.cos(2 * np.pi * t / 2.0)
    sig["guidance.reference_position"][:, 0] -= delta  # the reference station lags by δ
    m = metrics(t, sig)
    assert m["axial_error_rms_mm"] == pytest.approx(1e3 * b / math.sqrt(2), rel=1e-12)
    assert m["axial_error_max_mm"] == pytest.approx(1e3 * b, rel=1e-12)
    assert m["axial_error_mean_mm"] == pytest.approx(0.0, abs=1e-9)

    # on a 0.24 m-radius arc, the vehicle ahead of the reference station by Δs = 5 mm of arc length
    radius, ds = 0.24, 0.005
    t, sig = base_log(n)
    phi = V * t / radius
    on_arc = lambda a: np.stack([radius * np.sin(a), radius * (1 - np.cos(a)), np.full_like(a, DEPTH)], 1)  # noqa: E731
    tan_arc = lambda a: np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)  # noqa: E731
    sig["plant.position"] = on_arc(phi + ds / radius)
    sig["guidance.reference_position"] = on_arc(phi)
    sig["guidance.reference_tangent"] = tan_arc(phi)
    m = metrics(t, sig)
    # e_a = R sin(Δs/R) = Δs (1 − (Δs/R)²/6 + …)
    assert m["axial_error_rms_mm"] == pytest.approx(1e3 * radius * math.sin(ds / radius), rel=1e-9)
    assert m["axial_error_rms_mm"] == pytest.approx(1e3 * ds, rel=(ds / radius) ** 2)


def test_attitude_error_per_axis_is_the_composed_error_rotation():
    n = 1000  # 20 s, errors with a 4 s period: 5 whole periods, peaks on samples
    t, sig = base_log(n)
    w = 2 * np.pi / 4.0
    er, ep, ey = np.radians(1.0) * np.sin(w * t), np.radians(2.0) * np.cos(w * t), np.full(n, np.radians(0.5))
    q_sp = quat.from_euler(np.zeros(n), np.full(n, np.radians(10.0)), 0.5 * t)  # pitched and turning
    q = quat.multiply(q_sp, quat.from_euler(er, ep, ey))  # q = q_sp ⊗ q_e
    q[::2] *= -1.0  # the double cover must not matter
    sig["guidance.attitude_setpoint"], sig["plant.attitude"] = q_sp, q
    m = metrics(t, sig)
    assert m["attitude_roll_error_rms_deg"] == pytest.approx(1.0 / math.sqrt(2), rel=1e-9)
    assert m["attitude_roll_error_max_deg"] == pytest.approx(1.0, rel=1e-9)
    assert m["attitude_pitch_error_rms_deg"] == pytest.approx(2.0 / math.sqrt(2), rel=1e-9)
    assert m["attitude_pitch_error_max_deg"] == pytest.approx(2.0, rel=1e-9)
    assert m["attitude_yaw_error_rms_deg"] == pytest.approx(0.5, rel=1e-9)
    assert m["attitude_yaw_error_max_deg"] == pytest.approx(0.5, rel=1e-9)
    # the rotation angle is at least the largest axis and at most their root-sum-square (small angles)
    assert 2.0 <= m["attitude_error_angle_max_deg"] <= math.sqrt(1 + 4 + 0.25) + 1e-6


def test_cruise_only_figures_leave_out_turn_in_place():
    n_move, n_turn = 600, 400
    n = n_move + n_turn
    t, sig = base_log(n)
    yaw_err = np.zeros(n)
    yaw_err[:n_move] = np.radians(1.0)
    yaw_err[n_move:] = np.radians(30.0)  # turning in place at a tee: set-point far ahead
    sig["plant.attitude"] = quat.from_euler(np.zeros(n), np.zeros(n), yaw_err)
    sig["guidance.surge_setpoint"][n_move:] = 0.0
    sig["guidance.speed_limit"][n_move:] = 0.0
    m = metrics(t, sig)
    assert m["attitude_yaw_error_rms_cruise_deg"] == pytest.approx(1.0, rel=1e-9)
    assert m["attitude_yaw_error_max_cruise_deg"] == pytest.approx(1.0, rel=1e-9)
    assert m["attitude_yaw_error_rms_deg"] == pytest.approx(math.sqrt((n_move * 1.0 + n_turn * 900.0) / n), rel=1e-9)
    assert m["attitude_yaw_error_max_deg"] == pytest.approx(30.0, rel=1e-9)
    assert m["cruise_time_fraction"] == pytest.approx(n_move / n)


def test_energy_charge_and_currents():
    n_move, n_idle, n_turn = 1000, 300, 200
    n = n_move + n_idle + n_turn
    t, sig = base_log(n)
    T = t[-1]
    sig["plant.battery_voltage"] = 12.0 - 0.01 * t  # linear: the trapezoid rule is exact
    sig["plant.battery_current"] = np.full(n, 2.0)
    sig["plant.battery_current"][500] = 7.5  # a surge of current
    idle = slice(n_move, n_move + n_idle)
    turn = slice(n_move + n_idle, n)
    rng = np.random.default_rng(3)
    sig["plant.battery_current"][idle] = 0.3 + rng.uniform(-0.01, 0.01, n_idle)
    sig["plant.battery_current"][idle][np.argsort(sig["plant.battery_current"][idle])[n_idle // 2]] = 0.3
    sig["plant.battery_current"][turn] = 1.0
    for seg in (idle, turn):
        sig["guidance.surge_setpoint"][seg] = 0.0
        sig["plant.velocity"][seg, 0] = 0.001
    sig["plant.velocity"][turn, 5] = 0.3  # yawing in place: not idle
    sig["plant.motor_current"][200, 2] = -3.1
    m = metrics(t, sig)
    current = sig["plant.battery_current"]
    # ∫ V I dt with I piecewise linear between samples: I = 2 A except the listed samples
    expected = 2.0 * (12.0 * T - 0.005 * T**2)
    base = np.full(n, 2.0)
    extra = np.trapezoid((12.0 - 0.01 * t) * (current - base), t)
    assert m["energy_used_j"] == pytest.approx(expected + extra, rel=1e-12)
    assert m["charge_used_mah"] == pytest.approx(2.0 * T / 3.6, rel=1e-12)
    assert m["max_current_a"] == 7.5
    assert m["max_motor_current_a"] == pytest.approx(3.1)
    assert m["idle_current_a"] == pytest.approx(float(np.median(current[idle])), abs=0)
    assert m["idle_current_a"] == pytest.approx(0.3, abs=0.01)
    assert m["idle_time_s"] == pytest.approx(n_idle * DT, abs=DT)
    assert m["min_battery_voltage_v"] == pytest.approx(12.0 - 0.01 * T)
    # range: distance per SoC used, extrapolated to a full charge
    assert m["travel_range_estimate_m"] == pytest.approx(m["distance_travelled_m"] / (1e-4 * T), rel=1e-9)


def test_no_idle_sample_gives_none():
    t, sig = base_log(100)
    assert metrics(t, sig)["idle_current_a"] is None


def test_nominal_speed_is_median_over_cruise_and_max_speed():
    n_cruise, n_bend = 300, 500  # more time in the slow bend than cruising
    n = n_cruise + n_bend
    t, sig = base_log(n)
    sig["plant.velocity"][n_cruise:, 0] = 0.15
    sig["plant.velocity"][n_cruise:, 1] = 0.05  # sideslip in the bend: speed √(0.15² + 0.05²)
    sig["guidance.speed_limit"][n_cruise:] = 0.15
    sig["guidance.surge_setpoint"][n_cruise:] = 0.15
    sig["plant.velocity"][:n_cruise, 0] = V + 0.01 * np.sin(np.arange(n_cruise))
    sig["plant.velocity"][42, 0] = 0.55
    m = metrics(t, sig)
    assert m["nominal_speed_m_s"] == pytest.approx(float(np.median(sig["plant.velocity"][:n_cruise, 0])), abs=0)
    assert m["nominal_speed_m_s"] == pytest.approx(V, abs=2e-3)
    assert m["max_speed_m_s"] == pytest.approx(0.55)
    assert m["nominal_speed_out_m_s"] == m["nominal_speed_m_s"] and m["nominal_speed_back_m_s"] is None
    # the return leg (reverse travel) has its own, lower cap; the off-centre slow-down takes the
    # commanded speed below 95 % of it for a while: those samples are not cruise
    t, sig = base_log(n)
    back = slice(n // 2, n)
    sig["guidance.phase"][back] = 1
    v_back = 0.8 * V
    sig["guidance.speed_limit"][back] = v_back
    sig["guidance.surge_setpoint"][back] = -v_back
    sig["plant.velocity"][back, 0] = -v_back
    slow = slice(n // 2 + 100, n // 2 + 150)
    sig["guidance.speed_limit"][slow] = 0.9 * v_back
    sig["plant.velocity"][slow, 0] = -0.5 * v_back
    m = metrics(t, sig)
    assert m["nominal_speed_out_m_s"] == pytest.approx(V)
    assert m["nominal_speed_back_m_s"] == pytest.approx(v_back)
    assert m["nominal_speed_m_s"] == pytest.approx(float(np.median(np.r_[np.full(n // 2, V), np.full(n // 2 - 50, v_back)])))
    t, sig = base_log(n)
    sig["guidance.speed_limit"][:] = 0.0  # never commanded to move
    assert metrics(t, sig)["nominal_speed_m_s"] is None


def test_mission_time_and_success_flags():
    n = 1000
    t, sig = base_log(n)
    sig["guidance.phase"][400:] = 1
    sig["guidance.phase"][900:] = 2
    sig["guidance.done"][950:] = 1
    p = sig["plant.position"]
    m = metrics(t, sig, target_position=p[400], home_position=p[-1] + [0.02, 0, 0])
    assert m["mission_time_s"] == pytest.approx(t[950])
    assert m["target_time_s"] == pytest.approx(t[400])
    assert m["log_duration_s"] == pytest.approx(t[-1])
    assert m["reached_target"] and m["returned"] and m["done"] and m["success"]
    assert m["target_miss_distance_m"] == pytest.approx(0.0, abs=1e-12)
    assert m["home_miss_distance_m"] == pytest.approx(0.02)
    # the truth says the target was missed by 8 cm although the guidance switched phase
    m = metrics(t, sig, target_position=p[400] + [0, 0.08, 0])
    assert not m["reached_target"] and not m["success"]
    # never finished
    sig["guidance.done"][:] = 0
    sig["guidance.phase"][900:] = 1
    m = metrics(t, sig)
    assert m["reached_target"] and not m["returned"] and not m["done"] and not m["success"]
    assert m["mission_time_s"] == pytest.approx(t[-1])


def test_arrival_search_time_and_confirmation():
    """A guidance that confirms its arrival logs ``searching``: its time is the sum of the record
    intervals flagged (130 records × 20 ms = 2.6 s), the confirmation the last record's flag; a log
    without those signals gets neither key."""
    n = 500
    t, sig = base_log(n)
    assert "arrival_search_time_s" not in metrics(t, sig) and "arrival_confirmed" not in metrics(t, sig)
    searching, confirmed = np.zeros(n), np.zeros(n)
    searching[300:430] = 1
    confirmed[430:] = 1
    m = metrics(t, dict(sig, **{"guidance.searching": searching, "guidance.arrival_confirmed": confirmed}))
    assert m["arrival_search_time_s"] == pytest.approx(130 * DT) and m["arrival_confirmed"] is True
    confirmed[-1] = 0
    m = metrics(t, dict(sig, **{"guidance.searching": searching, "guidance.arrival_confirmed": confirmed}))
    assert m["arrival_confirmed"] is False


def test_contacts_and_clearance():
    n = 500
    t, sig = base_log(n)
    sig["plant.clearance"][100:110] = np.linspace(0.01, -0.0012, 10)
    sig["plant.contact"][108:112] = 1.0
    events = [
        ContactEvent(index=1, t_start=2.16, t_end=2.24, location=(0.8, 0.07, 0.5), primitive=0, pipe="p1", node=None,
                     max_penetration=0.0012, peak_acceleration=3.5, peak_acceleration_physical=20.0),
        {"t_start": 5.0, "t_end": 5.5, "location": [1.0, 0.0, 0.57], "pipe": "p2", "primitive": 3,
         "max_penetration": 0.0004, "peak_acceleration": 9.25},
    ]
    m = metrics(t, sig, events=events)
    assert m["contact_count"] == 2
    assert m["contact_peak_acceleration_m_s2"] == 9.25
    assert m["contact_peak_acceleration_physical_m_s2"] == 20.0  # only the first event has one
    assert m["contact_max_penetration_mm"] == pytest.approx(1.2)
    assert m["contact_time_s"] == pytest.approx(0.08 + 0.5)
    assert m["contact_logged_samples"] == 4
    assert m["min_wall_clearance_mm"] == pytest.approx(-1.2)
    assert m["min_wall_clearance_time_s"] == pytest.approx(t[109])
    m0 = metrics(t, base_log(n)[1])
    assert m0["contact_count"] == 0 and m0["contact_peak_acceleration_m_s2"] is None
    with pytest.raises(ValueError, match="peak_acceleration"):
        metrics(t, sig, events=[{"t_start": 0, "t_end": 1, "location": [0, 0, 0], "max_penetration": 0}])


def test_result_is_strict_json():
    t, sig = base_log(200)
    m = metrics(t, sig)
    back = json.loads(json.dumps(m, allow_nan=False))
    assert back == m
    assert all(isinstance(v, (int, float, bool, type(None))) for v in m.values())


def test_bad_logs_are_named():
    t, sig = base_log(50)
    bad = dict(sig)
    del bad["plant.clearance"]
    with pytest.raises(ValueError, match="plant.clearance"):
        metrics(t, bad)
    bad = dict(sig, **{"plant.position": sig["plant.position"][:, :2]})
    with pytest.raises(ValueError, match=r"plant.position.*\(T, 3\)"):
        metrics(t, bad)
    bad = dict(sig, **{"plant.radial_offset": sig["plant.radial_offset"].copy()})
    bad["plant.radial_offset"][13] = np.nan
    with pytest.raises(ValueError, match=r"plant.radial_offset.*record 13"):
        metrics(t, bad)
    with pytest.raises(ValueError, match="strictly increasing"):
        metrics(t[::-1], sig)
    with pytest.raises(ValueError, match="route_length"):
        metrics(t, sig, route_length=0.0)
    with pytest.raises(ValueError, match="reference_speed_nominal"):
        metrics(t, sig, reference_speed_nominal=-1.0)


def test_batch_summary_spread_and_rates():
    runs = [
        {"success": i != 7, "contact_count": 0 if i % 10 else 1, "radial_error_rms_mm": float(i + 1),
         "idle_current_a": None if i < 50 else 0.25, "done": True}
        for i in range(100)
    ]
    b = batch_summary(runs)
    assert b["runs"] == 100
    assert b["success_rate"] == pytest.approx(0.99)
    assert b["no_contact_rate"] == pytest.approx(0.90)
    assert b["rates"]["done"] == 1.0 and b["rates"]["success"] == pytest.approx(0.99)
    r = b["metrics"]["radial_error_rms_mm"]
    # values 1..100: median 50.5; p95 at rank 0.95·99 = 94.05 → 95 + 0.05·(96 − 95) = 95.05
    assert (r["min"], r["median"], r["max"], r["count"]) == (1.0, 50.5, 100.0, 100)
    assert r["p95"] == pytest.approx(95.05)
    assert r["mean"] == pytest.approx(50.5)
    assert b["metrics"]["idle_current_a"]["count"] == 50
    c = b["metrics"]["contact_count"]
    assert (c["min"], c["max"], c["mean"]) == (0.0, 1.0, pytest.approx(0.1))
    json.dumps(b, allow_nan=False)
    with pytest.raises(ValueError, match="no runs"):
        batch_summary([])


def test_acceptance_and_spec_sheet():
    t, sig = base_log(400)
    r = 0.004 * np.sin(2 * np.pi * t / 4.0)
    sig["plant.position"][:, 1] = r
    sig["plant.radial_offset"] = np.abs(r)
    sig["guidance.phase"][200:] = 1
    sig["guidance.phase"][390:] = 2
    sig["guidance.done"][395:] = 1
    m = metrics(t, sig)
    a = acceptance(m)
    assert a["passed"], a
    assert a["checks"]["radial_error_max_mm"]["passed"]
    worse = dict(m, radial_error_max_mm=16.0)
    assert not acceptance(worse)["passed"]
    assert not acceptance(dict(m, success=False))["passed"]
    rows = spec_sheet(m)
    assert {row["item"] for row in rows} >= {"1", "2", "3", "4", "5", "6", "8", "15", "16"}
    radial = next(row for row in rows if row["specification"].startswith("Radial positional"))
    assert radial["measured"].startswith(f"{m['radial_error_rms_mm']:.3g} / 4")


def test_idle_current_ignores_short_stops_and_reads_the_hold_after_the_mission():
    """Item 16: the instants where a turn in place starts or ends pass the speed and rate tests
    while the rotors work hard; only stretches ≥ IDLE_MIN_S count, and the station keeping after
    the mission (``hold``) is where a mission that never stops for long idles."""
    from mauv.mission.metrics import IDLE_MIN_S

    n = 1500
    t, sig = base_log(n)
    sig["plant.battery_current"] = np.full(n, 2.0)
    blip = slice(700, 700 + int(0.5 * IDLE_MIN_S / DT))          # a 0.5 s "stop" at 9 A
    sig["guidance.surge_setpoint"][blip] = 0.0
    sig["plant.velocity"][blip, :] = 0.0
    sig["plant.battery_current"][blip] = 9.0
    m = metrics(t, sig)
    assert m["idle_current_a"] is None and m["idle_time_s"] == 0.0
    # the hold: 3 s stopped at 0.4 A after 0.2 s of settling at 5 A while still turning
    nh = int(3.2 / DT)
    th, sh = base_log(nh)
    sh["guidance.surge_setpoint"][:] = 0.0
    sh["plant.velocity"][:] = 0.0
    sh["plant.velocity"][: int(0.2 / DT), 5] = 0.2
    sh["plant.battery_current"] = np.where(np.arange(nh) < int(0.2 / DT), 5.0, 0.4)
    m = metrics(t, sig, hold=(th, sh))
    assert m["idle_current_a"] == pytest.approx(0.4)
    assert m["idle_time_s"] == pytest.approx(3.0, abs=2 * DT)
