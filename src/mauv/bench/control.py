"""SITL closed-loop control benchmark (``mauv bench control``, issue 4; thesis §9.3, Figs. 9.8–9.10).

Every run is the SITL loop of :mod:`mauv.sim.sitl`: noisy sensors → attitude EKF + velocity
estimator → controller → plant. The metrics below read the runner's log of the plant outputs (the
evaluation tap; no block reads it), logged at the 250 Hz rate-loop rate.

Definitions (per set-point change; a *change* starts a ramp, its *window* runs to the next change
or the end of the run):

- attitude error e(t) = 2·acos|⟨q(t), q_d(t)⟩| (deg) between the TRUE attitude and the set-point;
- *settling time* = (last logged time in the window with e > 2°) − change time; ``None`` (not
  settled) if e > 2° at the window's last record; the run's value is the worst window;
- *overshoot* per axis (roll, pitch, yaw Euler angles, ZYX; axes stepped by ≥ 5° only) =
  max(0, max over [ramp end, window end] of sgn(step)·wrap(angle − target)) / |step|, in %;
- *attitude RMS* = RMS of e over [first change, end] (deg);
- *energy* = ∫ V_bus·I_bus dt over the run (J, true battery bus power); per window also the energy
  and the mean bus power over the window's last :data:`HOLD_S` s (attitude held: ``hold_power_w``);
- *motor reversal* = the applied throttle of one motor goes from ≥ +ε to ≤ −ε or back, with
  ε = :data:`REVERSAL_DEADBAND` (a hysteresis band, so noise around zero is not counted); counted
  per motor in each window, and per second of window; *chatter* = two reversals of the same motor
  less than :data:`CHATTER_WINDOW_S` apart (counted, per motor); *hold reversals* = reversals after
  the window has settled (within 2°, to the window's end: the set-point is held, nothing needs a
  motor to change direction — the jitter of thesis §9.1). A rest-to-rest turn at zero surge
  must brake each axis with differential thrust only, so every rotor that accelerated the turn
  reverses at least once: the literal "no sign reversals" criterion cannot hold and is reported
  as measured; chatter is the criterion that can;
- *rate-tracking RMS* (manual-mode joystick scenarios) = RMS over [first change, end] of the true
  body rates minus the rate set-point from the sticks (deg/s, per axis and the vector norm).

Monte-Carlo (``monte_carlo`` runs, :func:`mauv.sim.runner.simulate_batch`): the PLANT's damping
``d_lin``, ``d_quad`` (one factor per DOF for both) and added mass ``m_a`` (D^½ M_A D^½ with one
factor per DOF, M⁻¹ recomputed) are scaled by factors uniform in [1 − δ, 1 + δ] (δ = 0.2); the
first four runs are the all-low / all-high corners (damping, added mass) = (0.8, 0.8), (0.8, 1.2),
(1.2, 0.8), (1.2, 1.2). The controller and the estimators keep the nominal model. *Stable* = the
runner reports no divergence, the run settles within 2° in every window, and e stays below 2°
over the last 0.5 s.
"""

from __future__ import annotations

import os
import platform
import time

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core import quaternion as quat
from mauv.sim import sitl

REVERSAL_DEADBAND = 0.02
CHATTER_WINDOW_S = 0.2
#: The last seconds of each window, where the attitude is held: their mean bus power is ``hold_power_w``.
HOLD_S = 0.5
SETTLE_DEG = 2.0
TABLE_CONTROLLERS = ("segmented", "full", "model_based", "px4")
#: Controller rows that are not :data:`mauv.sim.sitl.CONTROLLERS` keys (``controllers=`` of
#: :func:`control_benchmark`, ``benchmarks/energy_breakdown.py``): row → (SITL controller, fields of
#: the controller file's ``[attitude]`` table replaced, :func:`with_attitude`). ``model_based_full``
#: is eq. 9.6 on the full quaternion error (eqs. 9.9–9.13), the pairing of thesis §9.2 /
#: Figs. 9.3–9.4; ``model_based`` takes the controller file's ``attitude.law`` (segmented).
#: ``model_based_full_yaw240`` also turns at most 240 °/s in yaw instead of the file's 360 °/s: the
#: energy-for-agility trade of ``benchmarks/rate_limit.py`` (docs/control.md, "Turn rate and energy").
TABLE_VARIANTS = {
    "model_based_full": ("model_based", {"law": "full"}),
    "model_based_full_yaw240": ("model_based", {"law": "full", "max_rate_deg_s": [180.0, 180.0, 240.0]}),
}
#: Every row of the benchmark's table, in order (the default of :func:`control_benchmark`).
TABLE_ROWS = TABLE_CONTROLLERS + tuple(TABLE_VARIANTS)
ATTITUDE_SCENARIOS = ("ramp_step", "mixed")
JOYSTICK_SCENARIOS = ("joystick_yaw", "joystick_mixed")
LOG_EVERY = 4


def with_attitude(ctrl, **fields):
    """``ctrl`` (a :class:`~mauv.control.config.ControllerSet`) rebuilt from its controller file with
    ``fields`` of the ``[attitude]`` table replaced (e.g. ``law="full"``, ``max_rate_deg_s=[…]``):
    every parameter derived from them (the cascade's attitude loop and the model-based law's
    reference, :func:`mauv.control.config.build_controller`) follows, and the new values are
    validated as a file's would be."""
    from mauv.control.config import build_controller

    cfg = ctrl.config.model_copy(update={"attitude": type(ctrl.config.attitude).model_validate(
        {**ctrl.config.attitude.model_dump(), **fields})})
    return build_controller(cfg, ctrl.vehicle, ctrl.report["source"])


def table_controller(ctrl, name: str):
    """(SITL controller key, ControllerSet) of a :data:`TABLE_CONTROLLERS` or :data:`TABLE_VARIANTS` row."""
    if name in TABLE_VARIANTS:
        key, fields = TABLE_VARIANTS[name]
        return key, with_attitude(ctrl, **fields)
    return name, ctrl


def reversal_times(throttle, time_s, deadband: float = REVERSAL_DEADBAND) -> list[np.ndarray]:
    """Per motor, the times (s) of sign reversals with hysteresis ±``deadband`` (module docstring)."""
    throttle = np.asarray(throttle)
    out = []
    for i in range(throttle.shape[-1]):
        x = throttle[:, i]
        state = np.where(x >= deadband, 1, np.where(x <= -deadband, -1, 0))
        nz = np.flatnonzero(state)
        flips = nz[1:][state[nz[1:]] != state[nz[:-1]]]
        out.append(np.asarray(time_s)[flips])
    return out


def geodesic_overshoot_pct(q_before, q_target, q_after) -> float:
    """Overshoot along the step's rotation axis (%): the step q_b* ⊗ q_t = exp(θ n / 2) (body axis n,
    angle θ); the residual r = q_t* ⊗ q has rotation vector φ; overshoot = max(0, max φ·n) / θ. On
    the geodesic q = q_b ⊗ exp(α n / 2), φ·n = α − θ: positive exactly when past the target.
    ``q_after``: (N, 4) attitudes after the ramp."""
    step = quat.multiply(quat.conjugate(q_before), q_target)
    step = step * np.sign(step[0] if step[0] != 0 else 1.0)
    theta = 2.0 * np.arctan2(np.linalg.norm(step[1:]), step[0])
    if theta < np.radians(1.0):
        return 0.0
    n = step[1:] / np.linalg.norm(step[1:])
    r = quat.multiply(quat.conjugate(q_target)[None], np.asarray(q_after))
    r = r * np.where(r[:, :1] < 0, -1.0, 1.0)
    half = np.arctan2(np.linalg.norm(r[:, 1:], axis=-1), r[:, 0])
    axis = r[:, 1:] / np.maximum(np.linalg.norm(r[:, 1:], axis=-1, keepdims=True), 1e-15)
    phi = 2.0 * half[:, None] * axis
    if theta > np.radians(170.0):
        # a ~180° step has no preferred direction: n points the way the vehicle went (the residual
        # is approached from −n: φ·n < 0 at the first sample between 10° and 170° away)
        size = np.linalg.norm(phi, axis=-1)
        far = np.flatnonzero((size > np.radians(10.0)) & (size < np.radians(170.0)))
        if far.size and phi[far[0]] @ n > 0:
            n = -n
        phi = phi[size < np.radians(170.0)]   # a residual near 180° has no direction either
    phi_n = phi @ n if len(phi) else np.zeros(1)
    return float(100.0 * max(0.0, phi_n.max()) / theta)


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def _windows(changes, t_end):
    ends = list(changes[1:]) + [t_end]
    return list(zip(changes, ends))


def attitude_metrics(result, sched, changes, *, batch_index=None) -> dict:
    """Metrics of one attitude-scenario run (module docstring); ``batch_index`` picks a batch member."""
    sig = result.signals
    pick = (lambda a: a) if batch_index is None else (lambda a: a[batch_index])
    t = result.time
    dt = float(t[1] - t[0])
    q = pick(sig["plant.attitude"])
    e = sitl.attitude_error_deg(q, sitl.setpoint_quaternion(sched, t))
    euler = pick(sig["plant.euler"])
    throttle = pick(sig["plant.throttle"])
    times = np.asarray(sched.times)
    rev = reversal_times(throttle, t)
    power = pick(sig["plant.battery_voltage"]) * pick(sig["plant.battery_current"])
    settle, overshoot, geo, windows = [], [], [], []
    for c, end in _windows(changes, t[-1] + dt):
        inside = (t >= c) & (t < end)
        ramp_end = times[np.searchsorted(times, c, side="right")]
        before, target = sitl.setpoint_euler(sched, c), sitl.setpoint_euler(sched, ramp_end)
        step = target - before   # the schedule's angles are continuous: a 180° yaw step stays +180°
        out = inside & (e > SETTLE_DEG)
        tail_out = bool(e[inside][-1] > SETTLE_DEG)
        s = None if tail_out else (float(t[out][-1] + dt - c) if np.any(out) else 0.0)
        after = inside & (t >= ramp_end)
        axes = {}
        for k, axis in enumerate(("roll", "pitch", "yaw")):
            if abs(step[k]) >= np.radians(5.0):
                err = np.sign(step[k]) * sitl.wrap(euler[after, k] - target[k])
                axes[axis] = float(100.0 * max(0.0, err.max()) / abs(step[k]))
        q_before, q_target = sitl.setpoint_quaternion(sched, c), sitl.setpoint_quaternion(sched, ramp_end)
        geodesic = geodesic_overshoot_pct(q_before, q_target, q[after])
        n_rev = [int(np.sum((r >= c) & (r < end))) for r in rev]
        chatter = [int(np.sum(np.diff(r[(r >= c) & (r < end)]) < CHATTER_WINDOW_S)) for r in rev]
        held_from = c + (s if s is not None else float(end - c))
        n_hold = [int(np.sum((r >= held_from) & (r < end))) for r in rev]
        windows.append({"start_s": float(c), "settle_s": s, "overshoot_pct": axes, "geodesic_overshoot_pct": geodesic, "reversals_per_motor": n_rev,
                        "hold_reversals_per_motor": n_hold,
                        "reversals_per_s_per_motor": [n / float(end - c) for n in n_rev], "chatter_per_motor": chatter,
                        "target_deg": np.degrees(target).tolist(), "error_at_end_deg": float(e[inside][-1]),
                        "energy_j": float(np.sum(power[inside]) * dt),
                        "hold_power_w": float(np.mean(power[inside & (t >= end - HOLD_S)]))})
        settle.append(s)
        overshoot.append(max(axes.values(), default=0.0))
        geo.append(geodesic)
    first = t >= changes[0]
    valid = [s for s in settle if s is not None]
    out = {
        "settle_s": None if len(valid) < len(settle) else max(valid),
        "overshoot_pct": max(overshoot),
        "geodesic_overshoot_pct": max(geo),
        "attitude_rms_deg": _rms(e[first]),
        "final_error_deg": float(np.max(e[t >= t[-1] - 0.5])),
        "energy_j": float(np.sum(power) * dt),
        "reversals_per_motor": [int(sum(w["reversals_per_motor"][i] for w in windows)) for i in range(throttle.shape[-1])],
        "reversals_per_s": float(sum(len(r[r >= changes[0]]) for r in rev) / (t[-1] + dt - changes[0])),
        "chatter_events": int(sum(sum(w["chatter_per_motor"]) for w in windows)),
        "hold_reversals": int(sum(sum(w["hold_reversals_per_motor"]) for w in windows)),
        "reversals_any_sign_change": int(sum(len(r) for r in reversal_times(throttle[t >= changes[0]], t[t >= changes[0]], 1e-12))),
        "windows": windows,
    }
    if "attitude.rate_setpoint" in sig:
        w_err = pick(sig["plant.velocity"])[first, 3:] - pick(sig["attitude.rate_setpoint"])[first]
        out["rate_tracking_rms_deg_s"] = float(np.degrees(np.sqrt(np.mean(np.sum(w_err ** 2, -1)))))
    if "ekf.attitude" in sig:
        out["estimator_error_rms_deg"] = _rms(sitl.attitude_error_deg(q, pick(sig["ekf.attitude"])))
    return out


def rate_metrics(result, changes) -> dict:
    """Rate-tracking RMS of a manual-mode run: true body rates − stick rate set-point (deg/s)."""
    sig, t = result.signals, result.time
    first = t >= changes[0]
    err = np.degrees(sig["plant.velocity"][first, 3:] - sig["manual.rate_setpoint"][first])
    rev = reversal_times(sig["plant.throttle"][first], t[first])
    return {"rate_rms_deg_s": {a: _rms(err[:, i]) for i, a in enumerate(("roll", "pitch", "yaw"))},
            "rate_rms_norm_deg_s": float(np.sqrt(np.mean(np.sum(err ** 2, -1)))),
            "peak_setpoint_deg_s": float(np.degrees(np.max(np.abs(sig["manual.rate_setpoint"])))),
            "reversals_per_motor": [len(r) for r in rev],
            "chatter_events": int(sum(np.sum(np.diff(r) < CHATTER_WINDOW_S) for r in rev))}


def perturbed_plants(vp, n: int, spread: float = 0.2, seed: int = 0):
    """``n`` copies of ``vp`` (leading batch axis) with scaled damping and added mass (module
    docstring) and the (n, 2, 6) factors [damping, added mass]."""
    rng = np.random.default_rng(seed)
    f = rng.uniform(1 - spread, 1 + spread, size=(n, 2, 6))
    corners = [(1 - spread, 1 - spread), (1 - spread, 1 + spread), (1 + spread, 1 - spread), (1 + spread, 1 + spread)]
    for i, (d, m) in enumerate(corners[:n]):
        f[i, 0], f[i, 1] = d, m
    m_a = np.asarray(vp.m_a)
    s = np.sqrt(f[:, 1])
    m_a_b = s[:, :, None] * m_a[None] * s[:, None, :]
    m_inv = np.linalg.inv(np.asarray(vp.m_rb)[None] + m_a_b)
    batched = jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x), (n, *np.shape(x))).copy(), vp)
    from mauv.core.pytree import replace

    return replace(batched, d_lin=np.asarray(vp.d_lin)[None] * f[:, 0], d_quad=np.asarray(vp.d_quad)[None] * f[:, 0],
                   m_a=m_a_b, m_inv=m_inv), f


def _spread(values) -> dict:
    v = np.asarray([np.nan if x is None else x for x in values], float)
    ok = v[np.isfinite(v)]
    if ok.size == 0:
        return {"n": 0}
    return {"n": int(ok.size), "min": float(ok.min()), "p5": float(np.percentile(ok, 5)), "median": float(np.median(ok)),
            "p95": float(np.percentile(ok, 95)), "max": float(ok.max())}


def monte_carlo_batch(vp, suite, ctrl, n: int, *, controller="model_based", scenario="ramp_step", duration_s=3.0,
                      spread=0.2, seed=0) -> dict:
    """The ±``spread`` damping / added-mass Monte-Carlo batch (module docstring)."""
    from mauv.sim.runner import simulate_batch
    from mauv.vehicle.plant import rest_state

    sched, changes = sitl.schedule(scenario)
    plants, factors = perturbed_plants(vp, n, spread, seed)
    key, ctrl = table_controller(ctrl, controller)
    system, params = sitl.sitl_system(vp, suite, ctrl, key, sched)
    params["plant"] = plants
    x0 = jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x), (n, *np.shape(x))).copy(), rest_state(vp))
    shared = [b.name for b in system.blocks if b.name != "plant"]
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    start = time.perf_counter()
    result = simulate_batch(system, params, duration_s, keys, log_every=LOG_EVERY, initial_states={"plant": x0},
                            shared=shared)
    wall = time.perf_counter() - start
    changes = changes[changes < duration_s]
    runs = []
    for b in range(n):
        failed = bool(np.asarray(result.status.failed)[b])
        m = attitude_metrics(result, sched, changes, batch_index=b) if not failed else None
        stable = (not failed) and m["settle_s"] is not None and m["final_error_deg"] < SETTLE_DEG
        runs.append({"stable": stable, "failed": failed, "factors": factors[b].tolist(),
                     **({k: m[k] for k in ("settle_s", "overshoot_pct", "attitude_rms_deg", "final_error_deg",
                                            "energy_j", "reversals_per_s", "chatter_events", "hold_reversals")}
                        if m else {})})
    keys_ = ("settle_s", "overshoot_pct", "attitude_rms_deg", "final_error_deg", "energy_j", "reversals_per_s",
             "chatter_events", "hold_reversals")
    return {"controller": controller, "scenario": scenario, "runs": n, "duration_s": duration_s, "spread": spread,
            "stable_runs": int(sum(r["stable"] for r in runs)), "all_stable": all(r["stable"] for r in runs),
            "spread_of": {k: _spread([r.get(k) for r in runs]) for k in keys_},
            "unstable": [r for r in runs if not r["stable"]], "simulate_s": wall}


def summarise_seeds(per_seed: list[dict]) -> dict:
    """Median over seeds of the scalar metrics (settle: worst seed; None if any seed did not settle)."""
    out = {}
    for k in ("overshoot_pct", "attitude_rms_deg", "final_error_deg", "energy_j", "reversals_per_s",
              "rate_tracking_rms_deg_s", "estimator_error_rms_deg"):
        vals = [r[k] for r in per_seed if k in r]
        if vals:
            out[k] = float(np.median(vals))
    settles = [r["settle_s"] for r in per_seed]
    out["settle_s_worst"] = None if any(s is None for s in settles) else float(max(settles))
    out["chatter_events_max"] = int(max(r["chatter_events"] for r in per_seed))
    out["hold_reversals_max"] = int(max(r["hold_reversals"] for r in per_seed))
    out["reversals_per_motor_max"] = np.max([r["reversals_per_motor"] for r in per_seed], axis=0).tolist()
    return out


def control_benchmark(
    design: str = "r1",
    suite: str = "consumer",
    *,
    imu_calibrated: bool = True,
    seeds=(0, 1, 2),
    controllers: tuple[str, ...] = TABLE_ROWS,
    monte_carlo: int = 100,
    monte_carlo_duration_s: float = 3.0,
    spread: float = 0.2,
    acceptance=(1.5, 5.0),
) -> dict:
    """SITL control benchmark; returns a JSON-able dict (module docstring for every definition).

    ``suite``: sensor preset name or TOML path; ``imu_calibrated``: the IMU's calibratable errors
    reduced to :data:`mauv.bench.estimation.CALIBRATED_RESIDUALS`; ``seeds``: noise realisations
    of each headline run; ``monte_carlo``: batch size of the model-based robustness batch (0: none);
    ``acceptance``: (settling time s, overshoot %) targets of the ramp-step.
    """
    from mauv.bench.estimation import calibrated_suite
    from mauv.control.config import load_controller
    from mauv.sensors.suite import load_suite
    from mauv.sim.runner import simulate
    from mauv.vehicle.design import build_params, load_design
    from mauv.vehicle.plant import rest_state

    unknown = [c for c in controllers if c not in TABLE_ROWS]
    if unknown:
        raise ValueError(f"controllers {unknown}: allowed {', '.join(TABLE_ROWS)}")
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise ValueError("seeds: give at least one seed")
    if int(monte_carlo) < 0 or not 0.0 < spread < 1.0 or not 0.5 < monte_carlo_duration_s <= sitl.DURATION_S:
        raise ValueError(f"monte_carlo={monte_carlo} (allowed ≥ 0), spread={spread} (allowed 0 < spread < 1), "
                         f"monte_carlo_duration_s={monte_carlo_duration_s} (allowed 0.5 < d ≤ {sitl.DURATION_S})")
    start = time.perf_counter()
    vp = build_params(load_design(design))
    ctrl = load_controller(design, vp)
    spec = load_suite(suite)
    if imu_calibrated:
        spec = calibrated_suite(spec)
    x0 = {"plant": rest_state(vp)}
    table, rates = [], []
    for name in controllers + ("manual",):
        scenarios = JOYSTICK_SCENARIOS if name == "manual" else ATTITUDE_SCENARIOS
        key, row_ctrl = table_controller(ctrl, name)
        system, params = sitl.sitl_system(vp, spec, row_ctrl, key)
        assert not sitl.controller_inputs_from_plant(system)
        for scenario in scenarios:
            sched, changes = sitl.schedule(scenario)
            params = dict(params, guidance=sched)
            runs = []
            for seed in seeds:
                r = simulate(system, params, sitl.DURATION_S, jax.random.PRNGKey(seed), log_every=LOG_EVERY,
                             initial_states=x0)
                runs.append(rate_metrics(r, changes) if name == "manual" else attitude_metrics(r, sched, changes))
            if name == "manual":
                rates.append({"scenario": scenario,
                              "rate_rms_norm_deg_s": float(np.median([m["rate_rms_norm_deg_s"] for m in runs])),
                              "rate_rms_deg_s": {a: float(np.median([m["rate_rms_deg_s"][a] for m in runs]))
                                                 for a in ("roll", "pitch", "yaw")},
                              "peak_setpoint_deg_s": runs[0]["peak_setpoint_deg_s"],
                              "chatter_events_max": int(max(m["chatter_events"] for m in runs)), "per_seed": runs})
            else:
                table.append({"controller": name, "scenario": scenario, **summarise_seeds(runs), "per_seed": runs})
    ramp = {row["controller"]: row for row in table if row["scenario"] == "ramp_step"}
    acc = {c: {"settle_ok": r["settle_s_worst"] is not None and r["settle_s_worst"] <= acceptance[0],
               "overshoot_ok": r["overshoot_pct"] <= acceptance[1],
               "no_chatter": r["chatter_events_max"] == 0,
               "no_reversals_literal": all(n == 0 for n in r["reversals_per_motor_max"])} for c, r in ramp.items()}
    beats = {}
    if "px4" in ramp:
        for c in [c for c in ramp if c == "segmented" or c.startswith("model_based")]:
            rows = [r for r in table if r["controller"] == c]
            base = {r["scenario"]: r for r in table if r["controller"] == "px4"}
            beats[c] = {r["scenario"]: {"attitude_rms": r["attitude_rms_deg"] < base[r["scenario"]]["attitude_rms_deg"],
                                        "energy": r["energy_j"] < base[r["scenario"]]["energy_j"]} for r in rows}
    mc = (monte_carlo_batch(vp, spec, ctrl, monte_carlo, duration_s=monte_carlo_duration_s, spread=spread)
          if monte_carlo else None)
    device = jax.devices()[0]
    out = {
        "benchmark": "control", "design": design, "suite": spec.suite.name, "imu_calibrated": imu_calibrated,
        "seeds": list(seeds), "duration_s": sitl.DURATION_S, "log_rate_hz": sitl.PLANT_RATE_HZ / LOG_EVERY,
        "reversal_deadband": REVERSAL_DEADBAND, "chatter_window_s": CHATTER_WINDOW_S,
        "table": table, "rate_tracking": rates, "acceptance_ramp_step": acc,
        "acceptance_targets": {"settle_s": acceptance[0], "overshoot_pct": acceptance[1]},
        "beats_px4": beats, "monte_carlo": mc,
        "wall_s": time.perf_counter() - start,
        "device": f"{device.platform}:{getattr(device, 'device_kind', '')}", "cpu_count": os.cpu_count(),
        "machine": platform.machine(), "python": platform.python_version(), "jax": jax.__version__,
        "date": time.strftime("%Y-%m-%d"),
    }
    import json

    return json.loads(json.dumps(out, default=_json_default))   # plain JSON types only


def _json_default(o):
    if isinstance(o, (np.generic,)):
        return o.item()
    if isinstance(o, (np.ndarray, jnp.ndarray)):
        return np.asarray(o).tolist()
    raise TypeError(type(o))
