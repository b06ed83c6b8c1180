"""The simulation engine (wiring, multi-rate runner, divergence guard, batching, logs).

Every expectation is computed independently: analytic solutions, or sample-and-hold timing written
out by hand with NumPy tick indices, never an earlier output of the engine.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mauv  # noqa: F401  (float64)
from mauv.core.block import Block
from mauv.sim.log import read_parquet, read_parquet_metadata, write_parquet, write_summary_json
from mauv.sim.runner import NONFINITE, SimulationDiverged, StopRule, simulate, simulate_batch
from mauv.sim.system import System, WiringError

DT = 1e-3  # 1 kHz base tick
KEY = jax.random.key(0)
TRACES: list[str] = []


# --- toy blocks ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Counter(Block):
    """n ← n + 1 on every update; outputs the new count and the update time."""

    def init(self, params, key):
        return jnp.zeros((), int)

    def step(self, params, state, inputs, t):
        return state + 1, {"n": state + 1, "t": t}


@dataclass(frozen=True)
class Sine(Block):
    """Stateless source y = amp·sin(2π·freq·t)."""

    def init(self, params, key):
        return ()

    def step(self, params, state, inputs, t):
        return (), {"y": params["amp"] * jnp.sin(2 * jnp.pi * params["freq"] * t)}


@dataclass(frozen=True)
class Constant(Block):
    def init(self, params, key):
        return ()

    def step(self, params, state, inputs, t):
        return (), {"y": jnp.asarray(params["value"], float)}


@dataclass(frozen=True)
class Probe(Block):
    """Outputs what it reads (to see which value of its source it got)."""

    inputs = ("u",)

    def init(self, params, key):
        return ()

    def step(self, params, state, inputs, t):
        return (), {"y": inputs["u"]}


@dataclass(frozen=True)
class LowPass(Block):
    """x' = (u − x)/τ with the exact zero-order-hold step x ← u + (x − u)·exp(−dt/τ).

    Outputs x at the update time t (before integrating to t + dt).
    """

    dt: float = DT
    inputs = ("u",)

    def init(self, params, key):
        return jnp.zeros(())

    def step(self, params, state, inputs, t):
        u = inputs["u"]
        return u + (state - u) * jnp.exp(-self.dt / params["tau"]), {"x": state}


@dataclass(frozen=True)
class Integrator(Block):
    """Vector x ← x + dt·u, outputs x before the update."""

    dt: float = DT
    inputs = ("u",)

    def init(self, params, key):
        return jnp.asarray(params["x0"], float)

    def step(self, params, state, inputs, t):
        return state + self.dt * inputs["u"], {"y": state}


@dataclass(frozen=True)
class Gain(Block):
    inputs = ("u",)

    def init(self, params, key):
        return ()

    def step(self, params, state, inputs, t):
        return (), {"y": -params["g"] * inputs["u"]}


@dataclass(frozen=True)
class Walk(Block):
    """Random start and random-walk steps, the key kept in the state."""

    def init(self, params, key):
        key, sub = jax.random.split(key)
        return {"key": key, "x": jax.random.normal(sub, (2,))}

    def step(self, params, state, inputs, t):
        key, sub = jax.random.split(state["key"])
        x = state["x"] + params["sigma"] * jax.random.normal(sub, (2,))
        return {"key": key, "x": x}, {"x": x}


@dataclass(frozen=True)
class Breaks(Block):
    """x ← x + 1 per update, NaN from t ≥ t_nan on."""

    def init(self, params, key):
        return {"x": jnp.zeros(())}

    def step(self, params, state, inputs, t):
        x = jnp.where(t >= params["t_nan"], jnp.nan, state["x"] + 1.0)
        return {"x": x}, {"x": x}


@dataclass(frozen=True)
class Tank(Block):
    """level ← level + inflow per update; unhealthy (code 1) above ``max``."""

    def init(self, params, key):
        return {"level": jnp.zeros(())}

    def step(self, params, state, inputs, t):
        level = state["level"] + params["inflow"]
        return {"level": level}, {"level": level}

    def health(self, params, state):
        return jnp.where(state["level"] > params["max"], 1, 0)

    def describe_fault(self, code):
        return {1: "tank overflow: level above max"}[code]


@dataclass(frozen=True)
class Pose(Block):
    """Vector, matrix and integer outputs for the logging tests."""

    def init(self, params, key):
        return ()

    def step(self, params, state, inputs, t):
        return (), {
            "p": jnp.stack([t, 2 * t, 3 * t]),
            "m": jnp.array([[t, 1.0], [2.0, -t]]),
            "flag": (t > 0.0025).astype(jnp.int32),
        }


@dataclass(frozen=True)
class Traced(Block):
    """Counts how often JAX traces its step."""

    def init(self, params, key):
        return jnp.zeros(())

    def step(self, params, state, inputs, t):
        TRACES.append(self.name)
        return state + params["gain"], {"x": state + params["gain"]}


def ticks(duration_s: float) -> np.ndarray:
    return np.arange(round(duration_s / DT))


# --- wiring ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("blocks", "connections", "message"),
    [
        ([Probe("p"), Counter("c")], {"q.u": "c.n"}, r"'q\.u'.*unknown block 'q'"),
        ([Probe("p"), Counter("c")], {"p.u": "z.n"}, r"'p\.u'.*unknown source block 'z'"),
        ([Probe("p"), Counter("c")], {"p.u": "c.n", "p.w": "c.n"}, r"'p\.w'.*has no input 'w' \(inputs: u\)"),
        ([Probe("p"), Counter("c")], {}, r"input p\.'u' is not connected.*connections\['p\.u'\]"),
        ([Probe("p"), Counter("c")], {"pu": "c.n"}, r"'pu'.*must be 'block\.input'"),
        ([Counter("c"), Counter("c")], {}, r"duplicate block name 'c' \(blocks\[0\] and \[1\]\)"),
        (
            [Counter("c", rate_hz=300.0)],
            {},
            r"block 'c': rate_hz=300 is not .* 1000 Hz .* near it: "
            r"333\.333 Hz \(every 3 ticks\), 250 Hz \(every 4 ticks\)",
        ),
        ([Counter("c", rate_hz=2000.0)], {}, r"near it: 1000 Hz \(every 1 tick\)"),
    ],
)
def test_wiring_errors_name_the_key(blocks, connections, message):
    with pytest.raises(WiringError, match=message):
        System(blocks, connections, DT)


def test_allowed_rates_and_unknown_source_output():
    System([Counter("a", rate_hz=250.0), Counter("b", rate_hz=1000 / 3)], {}, DT)  # every 4, 3 ticks
    system = System([Counter("c"), Probe("p")], {"p.u": "c.count"}, DT)
    missing = r"'p\.u' -> 'c\.count'.*'c' has no output 'count' \(outputs: n, t\)"
    with pytest.raises(WiringError, match=missing):
        simulate(system, {"c": None, "p": None}, 0.01, KEY)


def test_systems_compare_by_value():
    make = lambda: System([Counter("c"), Probe("p")], {"p.u": "c.n"}, DT)  # noqa: E731
    assert make() == make() and hash(make()) == hash(make())
    assert make() != System([Counter("c"), Probe("p")], {"p.u": "c.t"}, DT)


# --- timing and order ------------------------------------------------------------------------


def test_multirate_sample_and_hold():
    system = System(
        [Sine("src", rate_hz=50.0), Probe("probe"), Counter("c250", rate_hz=250.0)], {"probe.u": "src.y"}, DT
    )
    amp, freq = 2.0, 7.0
    result = simulate(system, {"src": {"amp": amp, "freq": freq}, "probe": None, "c250": None}, 0.1, KEY)
    k = ticks(0.1)
    np.testing.assert_array_equal(result.time, k * DT)  # record k is stamped t_k = k·dt
    held = (k // 20) * 20  # a 50 Hz block updates on every 20th tick of the 1 kHz base
    truth = amp * np.sin(2 * np.pi * freq * held * DT)
    np.testing.assert_allclose(result.signals["src.y"], truth, rtol=0, atol=1e-14)
    np.testing.assert_allclose(result.signals["probe.y"], truth, rtol=0, atol=1e-14)
    changes = np.flatnonzero(np.diff(result.signals["probe.y"])) + 1
    np.testing.assert_array_equal(changes, np.arange(20, 100, 20))  # held for exactly 20 ticks
    np.testing.assert_array_equal(result.signals["c250.n"], k // 4 + 1)
    np.testing.assert_array_equal(result.signals["c250.t"], (k // 4) * 4 * DT)


def test_execution_order_within_a_tick():
    params = {"c": None, "p": None}
    k = ticks(0.05)
    before = simulate(System([Counter("c"), Probe("p")], {"p.u": "c.n"}, DT), params, 0.05, KEY)
    np.testing.assert_array_equal(before.signals["p.y"], k + 1)  # same-tick value
    after = simulate(System([Probe("p"), Counter("c")], {"p.u": "c.n"}, DT), params, 0.05, KEY)
    np.testing.assert_array_equal(after.signals["p.y"], k)  # previous tick's value, 0 at first
    slow = simulate(System([Probe("p"), Counter("c", rate_hz=50.0)], {"p.u": "c.n"}, DT), params, 0.05, KEY)
    np.testing.assert_array_equal(slow.signals["p.y"], np.where(k == 0, 0, (k - 1) // 20 + 1))
    assert slow.signals["p.y"].dtype == np.asarray(jnp.zeros((), int)).dtype


def test_feedback_loop_shapes_and_one_tick_delay():
    # plant reads the controller listed after it, so it sees the controller's previous output.
    system = System([Integrator("plant"), Gain("ctrl")], {"plant.u": "ctrl.y", "ctrl.u": "plant.y"}, DT)
    x0, g = np.array([1.0, -2.0, 0.5]), 30.0
    result = simulate(system, {"plant": {"x0": x0}, "ctrl": {"g": g}}, 0.02, KEY)
    x, u = [x0], np.zeros(3)  # u: the held controller output, zeros before its first update
    for _ in range(19):
        x_now = x[-1]
        x.append(x_now + DT * u)
        u = -g * x_now
    np.testing.assert_allclose(result.signals["plant.y"], np.array(x), rtol=1e-14)
    np.testing.assert_allclose(result.signals["ctrl.y"], -g * np.array(x), rtol=1e-14)


LOWPASS = System([Constant("u"), LowPass("lp")], {"lp.u": "u.y"}, DT)


def test_lowpass_matches_exponential_and_initial_state():
    tau, u = 0.02, 1.5
    params = {"u": {"value": u}, "lp": {"tau": tau}}
    result = simulate(LOWPASS, params, 0.1, KEY)
    t = ticks(0.1) * DT
    np.testing.assert_allclose(result.signals["lp.x"], u * (1 - np.exp(-t / tau)), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(result.final_states["lp"], u * (1 - np.exp(-0.1 / tau)), rtol=1e-12)
    x0 = 4.0
    started = simulate(LOWPASS, params, 0.1, KEY, initial_states={"lp": jnp.asarray(x0)})
    np.testing.assert_allclose(started.signals["lp.x"], u + (x0 - u) * np.exp(-t / tau), rtol=1e-12)


def test_log_every_decimates():
    system = System([Counter("c")], {}, DT)
    result = simulate(system, {"c": None}, 0.05, KEY, log_every=5)
    k_logged = np.arange(4, 50, 5)  # the last tick of each chunk of 5
    np.testing.assert_array_equal(result.time, k_logged * DT)
    np.testing.assert_array_equal(result.signals["c.n"], k_logged + 1)
    np.testing.assert_array_equal(result.signals["c.t"], result.time)
    with pytest.raises(ValueError, match="multiple of log_every=7"):
        simulate(system, {"c": None}, 0.05, KEY, log_every=7)


# --- randomness, batching, compilation -------------------------------------------------------

WALK = System([Walk("w", rate_hz=100.0)], {}, DT)


def test_same_seed_is_bit_identical_other_seed_differs():
    params = {"w": {"sigma": 0.3}}
    a = simulate(WALK, params, 0.05, jax.random.key(7))
    b = simulate(WALK, params, 0.05, jax.random.key(7))
    c = simulate(WALK, params, 0.05, jax.random.key(8))
    np.testing.assert_array_equal(a.signals["w.x"], b.signals["w.x"])
    assert np.all(a.signals["w.x"] != c.signals["w.x"])
    held = a.signals["w.x"].reshape(5, 10, 2)  # 100 Hz: held for 10 ticks
    assert np.all(held == held[:, :1])


def test_batch_equals_loop_of_single_runs():
    taus, values = np.array([0.01, 0.02, 0.05]), np.array([1.0, -2.0, 0.5])
    system = System([Constant("u"), LowPass("lp"), Walk("w", rate_hz=100.0)], {"lp.u": "u.y"}, DT)
    params = {"u": {"value": values}, "lp": {"tau": taus}, "w": {"sigma": 0.3}}
    keys = jax.random.split(jax.random.key(3), 3)
    batch = simulate_batch(system, params, 0.03, keys, shared=("w",))
    assert batch.signals["lp.x"].shape == (3, 30) and batch.signals["w.x"].shape == (3, 30, 2)
    t = ticks(0.03) * DT
    for i in range(3):
        member = {"u": {"value": values[i]}, "lp": {"tau": taus[i]}, "w": {"sigma": 0.3}}
        single = simulate(system, member, 0.03, keys[i])
        for name, values_i in single.signals.items():
            np.testing.assert_array_equal(batch.signals[name][i], values_i, err_msg=name)
        truth = values[i] * (1 - np.exp(-t / taus[i]))
        np.testing.assert_allclose(single.signals["lp.x"], truth, rtol=1e-12)
    assert not batch.status.failed.any() and batch.valid.all()


@pytest.mark.parametrize("override", [None, "1"])
def test_importing_mauv_gives_jax_one_cpu_device_per_core(override):
    """simulate_batch splits a batch over these devices (docs/architecture.md); MAUV_CPU_DEVICES
    overrides the count, and a count the caller gave XLA is left alone."""
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("MAUV_CPU_DEVICES", "XLA_FLAGS")}
    if override:
        env["MAUV_CPU_DEVICES"] = override
    code = "import mauv, jax; print(len(jax.devices('cpu')))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert int(out.stdout.split()[-1]) == (int(override) if override else len(os.sched_getaffinity(0)))
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=3"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert int(out.stdout.split()[-1]) == 3
    env.pop("XLA_FLAGS")
    for bad in ("0", "two", "-1"):
        env["MAUV_CPU_DEVICES"] = bad
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
        assert out.returncode != 0 and f"MAUV_CPU_DEVICES = {bad!r}: allowed a whole number ≥ 1" in out.stderr


def test_new_parameter_values_do_not_recompile():
    system = System([Traced("tr")], {}, DT)
    first = simulate(system, {"tr": {"gain": 1.0}}, 0.01, KEY)
    traces = len(TRACES)
    assert traces > 0
    second = simulate(system, {"tr": {"gain": 2.5}}, 0.01, jax.random.key(1))
    assert len(TRACES) == traces  # same shapes: the cached compiled scan is reused
    np.testing.assert_allclose(first.signals["tr.x"], ticks(0.01) + 1.0)
    np.testing.assert_allclose(second.signals["tr.x"], 2.5 * (ticks(0.01) + 1.0))


# --- divergence guard ------------------------------------------------------------------------


def test_nonfinite_state_stops_the_run_with_a_clear_message():
    system = System([Counter("clock"), Breaks("bad", rate_hz=100.0)], {}, DT)
    with pytest.raises(SimulationDiverged) as caught:
        simulate(system, {"clock": None, "bad": {"t_nan": 0.0495}}, 0.1, KEY)
    message = str(caught.value)
    # 100 Hz updates at ticks 0, 10, …: the first one at t ≥ 0.0495 is tick 50.
    assert "t = 0.05 s (tick 50)" in message and "'bad' (Breaks)" in message
    assert "non-finite" in message and "x = nan" in message
    result = caught.value.result
    k = np.arange(50)
    np.testing.assert_array_equal(result.time, k * DT)  # only records before the failing tick
    np.testing.assert_array_equal(result.signals["bad.x"], k // 10 + 1.0)
    assert int(result.final_states["clock"]) == 51  # clock ran in tick 50 before 'bad', then froze
    assert int(result.status.tick) == 50 and int(result.status.block) == 1
    assert int(result.status.code) == NONFINITE


def test_divergence_message_shows_every_state_leaf():
    with pytest.raises(SimulationDiverged) as caught:
        simulate(WALK, {"w": {"sigma": np.nan}}, 0.05, jax.random.key(7))
    message = str(caught.value)
    assert "t = 0 s (tick 0) in block 'w' (Walk)" in message and "x = [nan nan]" in message
    assert "key = [" in message  # a typed PRNG key is shown as its key data
    assert len(caught.value.result.time) == 0 and caught.value.result.signals["w.x"].shape == (0, 2)


def test_health_fault_names_the_fault():
    system = System([Tank("tank")], {}, DT)
    with pytest.raises(SimulationDiverged) as caught:
        simulate(system, {"tank": {"inflow": 1.0, "max": 10.5}}, 0.05, KEY, log_every=5)
    message = str(caught.value)
    # level after tick k is k + 1: it passes 10.5 at tick 10.
    assert "t = 0.01 s (tick 10)" in message and "'tank'" in message
    assert "fault 1: tank overflow: level above max" in message and "level = 11." in message
    np.testing.assert_array_equal(caught.value.result.time, np.array([4, 9]) * DT)  # records of ticks 4, 9


def test_batch_divergence_is_reported_per_member():
    system = System([Counter("clock"), Breaks("bad", rate_hz=100.0)], {}, DT)
    t_nan = np.array([0.0295, np.inf, 0.0495])
    keys = jax.random.split(KEY, 3)
    result = simulate_batch(system, {"clock": None, "bad": {"t_nan": t_nan}}, 0.1, keys, shared=("clock",))
    np.testing.assert_array_equal(result.status.failed, [True, False, True])
    np.testing.assert_allclose(result.status.time, [0.03, np.nan, 0.05])
    np.testing.assert_array_equal(result.status.block, [1, -1, 1])
    np.testing.assert_array_equal(result.valid.sum(axis=1), [30, 100, 50])
    first = result.member(0)
    assert len(first.time) == 30 and "t = 0.03 s" in first.failure_message()
    np.testing.assert_array_equal(first.signals["bad.x"], np.arange(30) // 10 + 1.0)
    assert result.member(1).failure_message() is None and len(result.member(1).time) == 100


# --- early stop ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Timer(Block):
    """done = 1 from t ≥ t_done on."""

    def init(self, params, key):
        return ()

    def step(self, params, state, inputs, t):
        return (), {"done": jnp.where(t >= params["t_done"], 1.0, 0.0)}


TIMED = System([Counter("clock"), Timer("timer", rate_hz=100.0)], {}, DT)
# records every 10 ticks (10 ms), checked every 5 records (50 ms), 0.1 s kept after "done"
STOP = StopRule("timer.done", after_s=0.1, check_every=5)


def finished_records(t_done: float) -> int:
    """Records of a run that stops by STOP, by hand: the checks fall at the ends of the segments,
    t = 0.05 (g + 1) s, where the held output is the timer's update at the last multiple of 10 ms
    before it; the run ends at the first segment end ≥ 0.1 s after the first check that saw it."""
    seen = next(g for g in range(20) if 0.05 * (g + 1) - 0.01 >= t_done - 1e-12)  # timer at 100 Hz
    return 5 * (seen + 1 + 2)  # two more segments of 0.05 s


def test_stop_rule_ends_a_run_after_its_signal_and_the_hold():
    result = simulate(TIMED, {"clock": None, "timer": {"t_done": 0.23}}, 1.0, KEY, log_every=10, stop=STOP)
    n = finished_records(0.23)
    assert n == 35
    np.testing.assert_allclose(result.time, (np.arange(n) * 10 + 9) * DT)
    # the counter counts every tick simulated (tick k logs k + 1) and nothing after the stop
    np.testing.assert_array_equal(result.signals["clock.n"], np.arange(n) * 10 + 10)
    assert int(result.final_states["clock"]) == n * 10
    first_done = np.flatnonzero(result.signals["timer.done"] > 0.5)[0]
    assert result.time[first_done] == pytest.approx(0.239)  # the timer's update at 0.23 s, held
    # a check_every that does not divide the run's 100 records checks every 5 (the largest divisor ≤ 7)
    odd = simulate(TIMED, {"clock": None, "timer": {"t_done": 0.23}}, 1.0, KEY, log_every=10,
                   stop=StopRule("timer.done", after_s=0.1, check_every=7))
    assert len(odd.time) == n
    never = simulate(TIMED, {"clock": None, "timer": {"t_done": np.inf}}, 1.0, KEY, log_every=10, stop=STOP)
    assert len(never.time) == 100 and int(never.final_states["clock"]) == 1000


def test_stop_rule_ends_a_batch_when_every_member_has_finished():
    t_done = np.array([0.23, 0.53, 0.08])
    keys = jax.random.split(KEY, 3)
    result = simulate_batch(TIMED, {"clock": None, "timer": {"t_done": t_done}}, 1.0, keys, log_every=10,
                            stop=STOP, shared=("clock",))
    n = finished_records(0.53)
    assert result.signals["clock.n"].shape == (3, n)
    # every member keeps simulating until the last one has finished
    np.testing.assert_array_equal(result.signals["clock.n"], np.broadcast_to(np.arange(n) * 10 + 10, (3, n)))
    np.testing.assert_array_equal(np.asarray(result.final_states["clock"]), [n * 10] * 3)
    # one member that never finishes keeps the whole batch running; one that fails counts as finished
    t_done[1] = np.inf
    result = simulate_batch(TIMED, {"clock": None, "timer": {"t_done": t_done}}, 1.0, keys, log_every=10,
                            stop=STOP, shared=("clock",))
    assert len(result.time) == 100
    failing = System([Counter("clock"), Timer("timer", rate_hz=100.0), Breaks("bad", rate_hz=100.0)], {}, DT)
    params = {"clock": None, "timer": {"t_done": np.array([0.23, np.inf])}, "bad": {"t_nan": np.array([np.inf, 0.3])}}
    result = simulate_batch(failing, params, 1.0, keys[:2], log_every=10, stop=STOP, shared=("clock",))
    np.testing.assert_array_equal(result.status.failed, [False, True])
    assert len(result.time) == finished_records(0.23)


@pytest.mark.parametrize(
    ("stop", "message"),
    [
        (StopRule("clocks.done"), "no block 'clocks'"),
        (StopRule("timer.finished"), "block 'timer' has no output 'finished' (outputs: done)"),
    ],
)
def test_stop_rule_errors_name_the_value(stop, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        simulate(TIMED, {"clock": None, "timer": {"t_done": 0.2}}, 1.0, KEY, log_every=10, stop=stop)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"signal": "done"}, "signal = 'done': must be 'block.output'"),
    ({"signal": "timer.done", "after_s": -1.0}, "after_s = -1.0"),
    ({"signal": "timer.done", "check_every": 0}, "check_every = 0"),
])
def test_stop_rule_rejects_bad_fields(kwargs, message):
    with pytest.raises(ValueError, match=re.escape(message)):
        StopRule(**kwargs)


# --- logs ------------------------------------------------------------------------------------

POSE = System([Pose("pose", output_labels={"p": ("n", "e", "d")}), Counter("c", rate_hz=500.0)], {}, DT)


def test_parquet_round_trip(tmp_path: Path):
    result = simulate(POSE, {"pose": None, "c": None}, 0.005, KEY)
    path = write_parquet(result, tmp_path / "log.parquet", units={"pose.p": "m"}, metadata={"run": "test"})
    table = read_parquet(path)
    expected = ["time", "c.n", "c.t", "pose.flag", "pose.m.0_0", "pose.m.0_1", "pose.m.1_0", "pose.m.1_1"]
    expected += ["pose.p.n", "pose.p.e", "pose.p.d"]
    assert sorted(table) == sorted(expected) and next(iter(table)) == "time"
    t = np.arange(5) * DT
    np.testing.assert_array_equal(table["time"], t)
    for column, truth in {
        "pose.p.n": t, "pose.p.e": 2 * t, "pose.p.d": 3 * t,
        "pose.m.0_0": t, "pose.m.0_1": np.ones(5), "pose.m.1_0": 2 * np.ones(5), "pose.m.1_1": -t,
        "pose.flag": (t > 0.0025).astype(float), "c.n": np.arange(5) // 2 + 1.0,
    }.items():  # fmt: skip
        assert table[column].dtype == np.float64
        np.testing.assert_allclose(table[column], truth, rtol=0, atol=1e-15, err_msg=column)
    meta = read_parquet_metadata(path)
    assert meta["base_dt"] == DT and meta["log_every"] == 1 and meta["records"] == 5 and meta["run"] == "test"
    columns = ["pose.p.n", "pose.p.e", "pose.p.d"]
    assert meta["signals"]["pose.p"] == {"shape": [3], "unit": "m", "columns": columns}
    assert meta["signals"]["pose.m"]["shape"] == [2, 2] and meta["status"]["failed"] is False


def test_column_labels_must_fit():
    result = simulate(POSE, {"pose": None, "c": None}, 0.005, KEY)
    assert "pose.p.x" in result.to_columns({"pose.p": ("x", "y", "z")})
    with pytest.raises(ValueError, match="labels \\('a', 'b'\\) for signal 'pose.p'"):
        result.to_columns({"pose.p": ("a", "b")})
    with pytest.raises(ValueError, match="signal 'pose.m'"):
        result.to_columns({"pose.m": ("a", "b", "c", "d")})


def test_summary_json_converts_numpy_and_jax(tmp_path: Path):
    summary = {
        "rms": np.float64(0.25),
        "counts": np.arange(3),
        "track": jnp.array([1.0, jnp.nan]),
        "ok": np.bool_(True),
        "where": tmp_path,
        "pair": (np.int32(2), math.inf),
    }
    path = write_summary_json(tmp_path / "summary.json", summary)
    assert json.loads(path.read_text()) == {
        "rms": 0.25,
        "counts": [0, 1, 2],
        "track": [1.0, None],
        "ok": True,
        "where": str(tmp_path),
        "pair": [2, None],
    }


# --- runner internals: static schedule, packed carry, parameter-only work ---------------------


@dataclass(frozen=True)
class Solver(Block):
    """x ← x + dt·(A⁻¹b − x) with A⁻¹ = pinv(A) from the params: parameter-only work in step."""

    inputs = ("u",)

    def init(self, params, key):
        return jnp.zeros(2)

    def step(self, params, state, inputs, t):
        target = jnp.linalg.pinv(params["a"]) @ params["b"] + inputs["u"]
        return state + 0.1 * (target - state), {"x": state}


def _schedule_system():
    """Head (1 kHz) → 250 Hz and 100 Hz counters (not nested: 4 ∤ 10) → a 1 kHz probe of the
    100 Hz one; the head's solver reads the probe listed after it (held, one tick late)."""
    return System(
        [Solver("solve"), Counter("fast", rate_hz=250.0), Counter("slow", rate_hz=100.0), Probe("probe")],
        {"probe.u": "slow.n", "solve.u": "probe.y"},
        DT,
    )


def _schedule_truth(a, b, n_ticks):
    k = np.arange(n_ticks)
    probe = k // 10 + 1  # the 100 Hz counter, read on the same tick
    x, xs = np.zeros(2), []
    target0 = np.linalg.solve(a, b)
    for i in range(n_ticks):  # the solver reads the probe's previous-tick value (0 before it)
        xs.append(x.copy())
        x = x + 0.1 * (target0 + (probe[i - 1] if i else 0) - x)
    return k, probe, np.array(xs)


@pytest.mark.parametrize("hoist", [True, False])
def test_tick_structure_and_hoisting_match_hand_timing(monkeypatch, hoist):
    import mauv.sim.runner as runner

    monkeypatch.setattr(runner, "HOIST_PARAMETER_WORK", hoist)
    runner._compiled.cache_clear()
    try:
        a, b = np.array([[2.0, 0.5], [0.3, 1.0]]), np.array([1.0, -1.0])
        system = _schedule_system()
        params = {"solve": {"a": a, "b": b}, "fast": None, "slow": None, "probe": None}
        result = simulate(system, params, 0.06, KEY)
    finally:
        runner._compiled.cache_clear()
    k, probe, xs = _schedule_truth(a, b, 60)
    np.testing.assert_array_equal(result.signals["fast.n"], k // 4 + 1)
    np.testing.assert_array_equal(result.signals["fast.t"], (k // 4) * 4 * DT)
    np.testing.assert_array_equal(result.signals["slow.n"], probe)
    np.testing.assert_array_equal(result.signals["probe.y"], probe)
    np.testing.assert_allclose(result.signals["solve.x"], xs, rtol=1e-12, atol=1e-14)
    assert int(result.final_states["fast"]) == 15 and int(result.final_states["slow"]) == 6


def test_schedule_head_and_runs():
    from mauv.sim.runner import _schedule

    assert _schedule(_schedule_system()) == (1, [(4, (1,)), (10, (2,)), (1, (3,))])
    mixed = System([Counter("a"), Counter("b"), Counter("c", rate_hz=250.0), Counter("d", rate_hz=250.0),
                    Counter("e", rate_hz=50.0), Counter("f", rate_hz=250.0)], {}, DT)
    assert _schedule(mixed) == (2, [(4, (2, 3)), (20, (4,)), (4, (5,))])


def test_packing_round_trip_keeps_dtypes_and_keys():
    from mauv.sim.runner import _Packing

    tree = (
        {"q": jnp.arange(4.0), "m": jnp.eye(3), "flag": jnp.asarray(True), "n": jnp.int32(7)},
        {"key": jax.random.split(jax.random.key(3), 2), "raw": jax.random.PRNGKey(5), "i": jnp.asarray(-3)},
        (),
    )
    packing = _Packing(tree)
    vectors = packing.pack(tree)
    assert len(vectors) == len({np.dtype(np.float64), np.dtype(bool), np.dtype(np.int32), np.dtype(np.uint32),
                                 np.asarray(jnp.asarray(-3)).dtype})
    back = packing.unpack(vectors)
    assert jax.tree.structure(back) == jax.tree.structure(tree)
    for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(back)):
        assert x.dtype == y.dtype and x.shape == y.shape
        if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # records: vectors with a leading axis unpack to leaves with the same leading axis
    stacked = {g: jnp.stack([v, v]) for g, v in vectors.items()}
    rec = packing.unpack(stacked)
    assert rec[0]["m"].shape == (2, 3, 3) and rec[1]["key"].shape == (2, 2)


def test_progress_reports_the_simulated_time_without_recompiling():
    """``progress=`` receives increasing simulated times up to the run's end; the same compiled
    scan serves runs with and without a progress callback (the hook is host-side)."""
    from mauv.sim import runner as rn

    system = System([Counter("clock")], {}, 0.01)
    seen = []
    r1 = simulate(system, {"clock": None}, 2.0, jax.random.PRNGKey(0), progress=seen.append)
    size = rn._compiled.cache_info().currsize
    r2 = simulate(system, {"clock": None}, 2.0, jax.random.PRNGKey(0))
    assert rn._compiled.cache_info().currsize == size
    np.testing.assert_array_equal(r1.signals["clock.t"], r2.signals["clock.t"])
    assert len(seen) >= 10 and np.all(np.diff(seen) > 0) and seen[-1] == pytest.approx(2.0)
