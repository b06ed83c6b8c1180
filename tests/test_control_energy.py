"""Energy of attitude control (issue 4): the static hold-power floor of benchmarks/energy_breakdown.py
and the model-based-full controller variant.

Truth used: the plant's own equilibrium (plant_derivative: no angular or rotor acceleration at the
hold thrusts, its bus power).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from mauv.control.config import load_controller
from mauv.core import quaternion as quat
from mauv.core.pytree import replace
from mauv.vehicle import battery, thrusters
from mauv.vehicle.hydrostatics import restoring_forces
from mauv.vehicle.plant import plant_derivative, rest_state

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import energy_breakdown as eb  # noqa: E402
import rate_limit as rl  # noqa: E402


@pytest.fixture(scope="module")
def ctrl():
    return load_controller("r1")


@pytest.mark.parametrize("euler_deg", [(0.0, 45.0, 180.0), (20.0, -30.0, 90.0), (-15.0, 20.0, -45.0)])
def test_static_hold_is_a_plant_equilibrium(ctrl, euler_deg):
    """At the hold thrusts the thrusters' moment is the restoring moment, the rotors are in steady
    state, there is no surge force, and the plant's bus power V·I_b is the returned figure."""
    vp = ctrl.vehicle
    q = np.asarray(quat.from_euler(*np.radians(euler_deg)))
    hold = eb.static_hold(vp, q)
    omega = hold["rotor_speed"]
    v_motor = np.asarray(thrusters.voltage_for_speed(vp.thrusters, omega))
    x = replace(rest_state(vp, attitude=q), rotor_speed=omega)
    soc = battery.state_of_charge(vp.battery, x.charge)
    ocv = battery.open_circuit_voltage(vp.battery, soc)
    v_bus = float(ocv)
    for _ in range(20):   # the bus voltage depends on the throttles: fixed point
        throttle = v_motor / v_bus
        v_bus = float(battery.bus_voltage(vp.battery, vp.thrusters, soc, ocv, throttle, omega))
    deriv, out = plant_derivative(vp, x, v_motor / v_bus, np.zeros(6))
    # the thrusters' moment balances the restoring moment exactly; the angular acceleration left is
    # the hull's 0.1 % W − B residual force coupled through M⁻¹ (1e-6 to 4e-5 rad/s², against
    # several rad/s² for the restoring moment alone)
    g = np.asarray(restoring_forces(q, vp.weight, vp.buoyancy, vp.r_g, vp.r_b))
    np.testing.assert_allclose(np.asarray(out["wrench_thrusters"])[3:], g[3:], atol=1e-12)
    alone = np.linalg.norm(np.asarray(vp.m_inv)[3:, 3:] @ g[3:])
    assert np.linalg.norm(np.asarray(deriv.velocity)[3:]) < 1e-4 * alone
    np.testing.assert_allclose(np.asarray(deriv.rotor_speed), 0.0, atol=1e-6 * np.max(np.abs(omega)))
    assert abs(float(np.asarray(out["wrench_thrusters"])[0])) < 1e-9
    np.testing.assert_allclose(float(out["battery_voltage"] * out["battery_current"]), hold["bus_w"], rtol=1e-9)
    assert hold["bus_w"] > float(vp.battery.hotel_power)




def test_model_based_full_variant_flies_the_full_law(ctrl):
    """The model_based_full variant is the model-based controller with the full quaternion error;
    the model_based row keeps the file's law; the yaw240 variant also limits the yaw rate of both
    the model-based reference and the cascade, and keeps the other limits and the gains."""
    from mauv.bench import control as bc
    from mauv.control.modes import controller_system

    key, row = bc.table_controller(ctrl, "model_based_full")
    _, params, _ = controller_system(row, key)
    assert key == "model_based" and params["model_based"].law == "full"
    key, row = bc.table_controller(ctrl, "model_based")
    _, params, _ = controller_system(row, key)
    assert params["model_based"].law == ctrl.config.attitude.law
    key, row = bc.table_controller(ctrl, "model_based_full_yaw240")
    _, params, _ = controller_system(row, key)
    expected = np.radians([*ctrl.config.attitude.max_rate_deg_s[:2], 240.0])
    assert key == "model_based" and params["model_based"].law == "full"
    np.testing.assert_allclose(np.asarray(params["model_based"].attitude.max_rate), expected, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(row.attitude.max_rate), expected, rtol=1e-15)
    np.testing.assert_array_equal(np.asarray(row.attitude.gains), np.asarray(ctrl.attitude.gains))
    np.testing.assert_array_equal(np.asarray(row.model_based.sliding_gain), np.asarray(ctrl.model_based.sliding_gain))
    assert ctrl.config.attitude.law == "segmented" and float(ctrl.attitude.max_rate[2]) == np.radians(360.0)
    with pytest.raises(ValueError, match="max_rate_deg_s"):
        bc.with_attitude(ctrl, max_rate_deg_s=[180.0, 180.0, -1.0])
    assert set(bc.TABLE_VARIANTS) <= set(eb.VARIANTS) and set(bc.TABLE_ROWS) == set(eb.VARIANTS)
    with pytest.raises(ValueError, match="allowed"):
        eb.controller_variant(ctrl, "model_based:keep-surge")


@pytest.mark.parametrize(("args", "message"), [
    ((["px4"], [240.0]), "allowed full, segmented, model_based, model_based_full"),
    ((["full"], [240.0, 0.0]), "every limit must be > 0"),
])
def test_rate_limit_sweep_rejects_bad_arguments_by_name(args, message):
    """benchmarks/rate_limit.py names a bad controller or yaw limit before it flies anything."""
    controllers, yaws = args
    with pytest.raises(SystemExit, match=message):
        rl.sweep(yaws, controllers, ("ramp_step",), (0,))
