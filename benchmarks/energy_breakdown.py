#!/usr/bin/env python
"""Where the energy of one SITL attitude run goes (issue 4: segmented / model-based vs the PX4 baseline).

Runs ONE seed of the ``ramp_step`` and ``mixed`` scenarios (:mod:`mauv.sim.sitl`, the loop of
``mauv bench control``: noisy calibrated consumer sensors → EKF + velocity estimator → controller →
plant) for each named controller variant and prints the benchmark's own metrics
(:func:`mauv.bench.control.attitude_metrics`: settle, overshoot, attitude RMS, energy) and an
energy breakdown:

- by phase: before the first change, per window *transient* (change → settled within 2°) and
  *hold* (settled → window end);
- by source: the battery bus energy ∫V·I_b dt equals Σ_i ∫ v_i I_i dt (each ESC's motor power,
  ``plant.electrical_power``) + P_hotel·t exactly (the bus model of :mod:`mauv.vehicle.battery`);
  each motor's electrical energy splits into copper loss ∫ R I² dt and the rest
  ∫ k_e ω I dt = ∫ v I − R I² dt (what the winding converts to/from shaft work: negative while
  the rotor is braked by the water or plug-reversed, i.e. regeneration);
- by motor.

Variants: the rows of ``mauv bench control`` (:data:`mauv.bench.control.TABLE_ROWS`):
``segmented``, ``full``, ``model_based`` (the controller file's law: segmented), ``px4``; and
:data:`mauv.bench.control.TABLE_VARIANTS`: ``model_based_full`` (eq. 9.6 with the full
quaternion error of eqs. 9.9–9.13) and ``model_based_full_yaw240`` (the same, yaw rate ≤ 240 °/s).

:func:`static_hold` is the physical floor of the hold power: what holding an attitude at rest
costs with the exact restoring moment and nothing else.

Usage: ``.venv/bin/python benchmarks/energy_breakdown.py [--seed 0] [--scenarios ramp_step mixed]
[--controllers segmented model_based_full px4] [--json]``. One SITL run of 6 s takes ≈ 10–60 s on
the shared 2-core machine (most of it compilation, cached across runs).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import numpy as np

import mauv  # noqa: F401  (float64)
from mauv.bench import control as bc
from mauv.bench import machine_info
from mauv.sim import sitl

VARIANTS = bc.TABLE_ROWS
#: The attitudes (roll, pitch, yaw °) the scenarios hold: ramp_step's end, mixed's first and second.
HELD_ATTITUDES_DEG = ((0.0, 45.0, 180.0), (20.0, -30.0, 90.0), (-15.0, 20.0, -45.0))


def controller_variant(ctrl, variant: str):
    """(SITL controller key, ControllerSet) for a row name of :data:`VARIANTS`."""
    from mauv.bench.control import table_controller

    if variant not in VARIANTS:
        raise ValueError(f"controller variant {variant!r}: allowed {', '.join(VARIANTS)}")
    return table_controller(ctrl, variant)


def static_hold(vp, q) -> dict:
    """Least power that holds attitude ``q`` at rest: the thrusts whose wrench is exactly the
    restoring moment g(q) (eq. 2.15, rows K, M, N) with zero surge force, T = A⁺[0, K, M, N] (the
    four-thruster allocation is square, so this is the only such set), each rotor at the steady
    speed for its thrust (advance speed 0), its motor at the steady voltage V(ω) (eq. 5.25) and
    current I = (V − k_e ω)/R. Bus power = Σ V_i I_i + P_hotel (:mod:`mauv.vehicle.battery`: each
    ESC draws θ_i·I_i at bus voltage V, θ_i·V = V_i), independent of the battery state.

    Returns ``{"bus_w", "motors_w" (n), "thrust" (n, N), "rotor_speed" (n, rad/s), "torque" (3)}``."""
    from mauv.control.mixer import axis_allocation
    from mauv.vehicle import thrusters
    from mauv.vehicle.hydrostatics import restoring_forces

    tp = vp.thrusters
    g = np.asarray(restoring_forces(np.asarray(q, float), vp.weight, vp.buoyancy, vp.r_g, vp.r_b))
    request = np.concatenate([[0.0], g[3:]])
    reverse = np.zeros(len(np.asarray(tp.spin)), bool)
    for _ in range(3):   # κ depends on each rotor's direction: iterate the direction pattern
        thrust = np.linalg.pinv(np.asarray(axis_allocation(tp, reverse))) @ request
        reverse = thrust < 0.0
    omega = np.asarray(thrusters.speed_for_thrust(tp, thrust, np.zeros_like(thrust)))
    volts = np.asarray(thrusters.voltage_for_speed(tp, omega))
    amps = np.asarray(thrusters.motor_current(tp, volts, omega))
    motors = volts * amps
    return {"bus_w": float(motors.sum() + float(vp.battery.hotel_power)), "motors_w": motors, "thrust": thrust,
            "rotor_speed": omega, "torque": g[3:]}


def breakdown(result, sched, changes, vp) -> dict:
    """Energy by phase, by source and by motor (module docstring) + the benchmark metrics."""
    m = bc.attitude_metrics(result, sched, changes)
    sig, t = result.signals, result.time
    dt = float(t[1] - t[0])
    bus = sig["plant.battery_voltage"] * sig["plant.battery_current"]
    p_motor = sig["plant.electrical_power"]                       # (N, n) v_i·I_i
    i_motor = sig["plant.motor_current"]
    copper = i_motor ** 2 * np.asarray(vp.thrusters.resistance)[None]
    hotel = float(vp.battery.hotel_power)
    phases = [("before", 0.0, float(changes[0]))]
    for k, w in enumerate(m["windows"]):
        start = w["start_s"]
        end = float(changes[k + 1]) if k + 1 < len(changes) else float(t[-1] + dt)
        settled = start + (w["settle_s"] if w["settle_s"] is not None else end - start)
        phases += [(f"w{k}_transient", start, settled), (f"w{k}_hold", settled, end)]
    by_phase = {}
    for name, a, b in phases:
        sel = (t >= a) & (t < b)
        by_phase[name] = {"t0": a, "t1": b, "bus_j": float(bus[sel].sum() * dt),
                          "motors_j": (p_motor[sel].sum(0) * dt).round(2).tolist(),
                          "copper_j": float(copper[sel].sum() * dt),
                          "mean_bus_w": float(bus[sel].mean()) if sel.any() else 0.0}
    total_motor = p_motor.sum(0) * dt
    return {
        "settle_s": m["settle_s"], "overshoot_pct": m["overshoot_pct"], "geodesic_overshoot_pct": m["geodesic_overshoot_pct"],
        "attitude_rms_deg": m["attitude_rms_deg"], "final_error_deg": m["final_error_deg"], "energy_j": m["energy_j"],
        "reversals_per_motor": m["reversals_per_motor"], "chatter_events": m["chatter_events"],
        "hold_reversals": m["hold_reversals"],
        "hotel_j": hotel * float(t[-1] + dt), "motors_j": total_motor.round(2).tolist(),
        "motors_total_j": float(total_motor.sum()), "copper_j": float(copper.sum() * dt),
        "emf_j": float(total_motor.sum() - copper.sum() * dt),
        "by_phase": by_phase,
    }


def run(variants, scenarios, seed: int = 0, design: str = "r1"):
    from mauv.bench.estimation import calibrated_suite
    from mauv.control.config import load_controller
    from mauv.sensors.suite import load_suite
    from mauv.sim.runner import simulate
    from mauv.vehicle.design import build_params, load_design
    from mauv.vehicle.plant import rest_state

    vp = build_params(load_design(design))
    ctrl0 = load_controller(design, vp)
    spec = calibrated_suite(load_suite("consumer"))
    rows = []
    for variant in variants:
        key, ctrl = controller_variant(ctrl0, variant)
        system, params = sitl.sitl_system(vp, spec, ctrl, key)
        for scenario in scenarios:
            sched, changes = sitl.schedule(scenario)
            r = simulate(system, dict(params, guidance=sched), sitl.DURATION_S, jax.random.PRNGKey(seed),
                         log_every=bc.LOG_EVERY, initial_states={"plant": rest_state(vp)})
            rows.append({"controller": variant, "scenario": scenario, "seed": seed, **breakdown(r, sched, changes, vp)})
    return rows


def _fmt(x, f="{:.1f}"):
    return "—" if x is None else f.format(x)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controllers", nargs="+", default=list(VARIANTS),
                    help=f"any of {', '.join(VARIANTS)}")
    ap.add_argument("--scenarios", nargs="+", default=list(bc.ATTITUDE_SCENARIOS), choices=bc.ATTITUDE_SCENARIOS)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="one JSON line per run instead of the table")
    ap.add_argument("--floors", action="store_true",
                    help="only print static_hold's bus power for the held attitudes of the scenarios (one JSON line each)")
    args = ap.parse_args(argv)
    if args.floors:
        from mauv.core import quaternion as quat
        from mauv.vehicle.design import build_params, load_design

        vp = build_params(load_design("r1"))
        for euler in HELD_ATTITUDES_DEG:
            q = np.asarray(quat.from_euler(*np.radians(euler)))
            print(json.dumps({"static_hold": "r1", "euler_deg": euler, "bus_w": static_hold(vp, q)["bus_w"],
                              "machine": machine_info(), "date": time.strftime("%Y-%m-%d")}))
        return None
    from mauv.core.config import enable_compilation_cache

    enable_compilation_cache()
    rows = run(args.controllers, args.scenarios, args.seed)
    if args.json:
        for r in rows:
            print(json.dumps(r))
        return rows
    print("| controller | scenario | settle (s) | overshoot % | att RMS (°) | end err (°) | energy (J) | motors (J) | copper (J) "
          "| hotel (J) | transient / hold bus J per window | motor J (1..n) | reversals |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        win = "; ".join(f"{_fmt(r['by_phase'][f'w{k}_transient']['bus_j'])}/{_fmt(r['by_phase'][f'w{k}_hold']['bus_j'])}"
                        for k in range(sum(1 for p in r["by_phase"] if p.endswith("_hold"))))
        print(f"| {r['controller']} | {r['scenario']} | {_fmt(r['settle_s'], '{:.2f}')} | {r['overshoot_pct']:.2f} | "
              f"{r['attitude_rms_deg']:.1f} | {r['final_error_deg']:.2f} | {r['energy_j']:.1f} | {r['motors_total_j']:.1f} | "
              f"{r['copper_j']:.1f} | {r['hotel_j']:.1f} | {win} | {', '.join(f'{x:.1f}' for x in r['motors_j'])} | "
              f"{r['reversals_per_motor']} |")
    return rows


if __name__ == "__main__":
    main()
