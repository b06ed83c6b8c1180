"""Cost of one rate-loop update and of the inverse thruster model inside it (SITL speed, issue 5).

Usage: taskset -c 1 .venv/bin/python benchmarks/rate_step_micro.py
Prints µs per `rate_step` update (r1, a scan of 2000 updates, best of 5) and µs per
`thrusters.speed_for_thrust` call on four rotors (the 64-step bisection of the inverse model).
"""
import time, jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
from mauv.control.config import load_controller
from mauv.control.rate import rate_init, rate_step
from mauv.vehicle import thrusters
ctrl = load_controller("r1")
rp = jax.tree_util.tree_map(jnp.asarray, ctrl.rate)
tp = rp.model.thrusters
def loop(n):
    def body(s, i):
        w = 0.01 * jnp.sin(0.01 * i) * jnp.ones(3)
        s, o = rate_step(rp, s, jnp.array([0.1, 0.2, 0.3]) * jnp.sin(0.003 * i), 0.5, w, jnp.array([0.2, 0, 0]), jnp.array([1.0, 0, 0, 0]), 11.0)
        return s, o["throttle"]
    return jax.lax.scan(body, rate_init(rp), jnp.arange(n))[1]
f = jax.jit(loop, static_argnums=0)
f(2000).block_until_ready()
best = 1e9
for _ in range(5):
    t0 = time.perf_counter(); f(2000).block_until_ready(); best = min(best, time.perf_counter() - t0)
print("rate_step µs/update", best / 2000 * 1e6)
def inv(n):
    def body(c, i):
        T = jnp.sin(0.01 * i + jnp.arange(4.0)) * 2.0
        w = thrusters.speed_for_thrust(tp, T, 0.1 * jnp.ones(4))
        return c + jnp.sum(w), None
    return jax.lax.scan(body, 0.0, jnp.arange(n))[0]
g = jax.jit(inv, static_argnums=0); g(2000).block_until_ready()
best = 1e9
for _ in range(5):
    t0 = time.perf_counter(); g(2000).block_until_ready(); best = min(best, time.perf_counter() - t0)
print("speed_for_thrust µs/call", best / 2000 * 1e6)
