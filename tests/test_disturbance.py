"""The white process disturbance (mauv.sim.disturbance) against the statistics it claims."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from scipy.stats import chi2

from mauv.sim.disturbance import ProcessDisturbance, disturbance_params
from mauv.sim.runner import simulate, simulate_batch
from mauv.sim.scenario import Schedule, ScheduleBlock
from mauv.sim.system import System
from mauv.vehicle.block import DisturbedPlantBlock
from mauv.vehicle.plant import mass_matrix, rest_state

RATE = 1000.0
WRENCH_IN = np.array([1.0, -2.0, 3.0, 0.1, -0.2, 0.3])


def _schedule(n_thrusters: int) -> Schedule:
    return Schedule(times=np.array([0.0]), throttle=np.zeros((1, n_thrusters)), wrench=WRENCH_IN[None])


def test_wrench_is_the_input_plus_mass_times_white_acceleration(r1_params):
    """τ_out − τ_in = M w: M⁻¹(τ_out − τ_in)/σ is standard normal per axis (χ² on the sample
    variance), zero-mean, and white (lag-1 correlation inside its 4σ band)."""
    accel_psd, angular_psd = np.array([1e-4, 2e-4, 4e-4]), 1e-2
    dp = disturbance_params(r1_params, accel_psd, angular_psd, RATE)
    system = System(
        (ScheduleBlock("src"), ProcessDisturbance("dist")), {"dist.wrench": "src.wrench"}, 1.0 / RATE
    )
    n = 4000
    result = simulate(system, {"src": _schedule(r1_params.n_thrusters), "dist": dp}, n / RATE, jax.random.PRNGKey(3))
    tau_d = result.signals["dist.wrench"] - WRENCH_IN
    np.testing.assert_allclose(result.signals["dist.disturbance"], tau_d, rtol=0, atol=1e-12)
    w = np.linalg.solve(np.asarray(mass_matrix(r1_params)), tau_d.T).T
    sigma = np.sqrt(np.concatenate([accel_psd, np.full(3, angular_psd)]) * RATE)
    z = w / sigma
    lo, hi = chi2.ppf([1e-4, 1 - 1e-4], n)
    for axis in range(6):
        assert lo < np.sum(z[:, axis] ** 2) < hi, axis
        assert abs(z[:, axis].mean()) < 4.5 / np.sqrt(n), axis
        assert abs(np.mean(z[1:, axis] * z[:-1, axis])) < 4.5 / np.sqrt(n), axis


def test_velocity_random_walk_and_rotor_ou_have_the_psd(r1_params):
    """On the plant (vehicle at rest, thrusters off) the across-member velocity variance after
    T = 40 ms is q·T per body axis (white noise of PSD q integrated; M⁻¹ M w = w exactly), to the
    sampling error of 512 members and the damping's exp(−2dT/m) (< 1 % here); each rotor at zero
    set-point, ω̇ = −ω/τ + ω̇_ext, is an Ornstein–Uhlenbeck process of variance
    q_ω τ/2 (1 − e^{−2T/τ}) (Gardiner, *Stochastic Methods*, §3.8.4)."""
    q = np.array([1e-3, 2e-3, 4e-3, 1e-1, 2e-1, 4e-1])
    q_rotor = np.array([1.0, 2.0, 4.0, 8.0])
    dp = disturbance_params(r1_params, q[:3], q[3:], RATE, rotor_psd=q_rotor)
    system = System(
        (ScheduleBlock("src"), ProcessDisturbance("dist"), DisturbedPlantBlock("plant")),
        {"dist.wrench": "src.wrench", "plant.wrench": "dist.wrench", "plant.throttle": "src.throttle",
         "plant.rotor_accel": "dist.rotor_accel"},
        1.0 / RATE,
    )
    zero = Schedule(times=np.array([0.0]), throttle=np.zeros((1, r1_params.n_thrusters)), wrench=np.zeros((1, 6)))
    members, horizon = 512, 0.04
    keys = jax.random.split(jax.random.PRNGKey(11), members)
    init = jax.tree.map(lambda leaf: np.broadcast_to(np.asarray(leaf), (members, *np.shape(leaf))),
                        {"plant": rest_state(r1_params)})
    result = simulate_batch(system, {"src": zero, "dist": dp, "plant": r1_params}, horizon, keys,
                            log_every=40, initial_states=init, shared=("src", "dist", "plant"))
    nu = np.asarray(result.final_states["plant"].velocity)
    variance = nu.var(axis=0, ddof=1)
    lo, hi = chi2.ppf([1e-4, 1 - 1e-4], members - 1) / (members - 1)
    ratio = variance / (q * horizon)
    assert np.all((ratio > lo) & (ratio < hi * 1.01)), ratio
    tau = float(np.asarray(r1_params.thrusters.time_constant).ravel()[0])
    omega = np.asarray(result.final_states["plant"].rotor_speed)
    expected = q_rotor * tau / 2.0 * (1.0 - np.exp(-2.0 * horizon / tau))
    ratio = omega.var(axis=0, ddof=1) / expected
    assert np.all((ratio > lo * 0.99) & (ratio < hi * 1.01)), ratio  # RK4 of the OU: ≪ 1 % off


@pytest.mark.parametrize(("accel", "angular", "rate", "message"), [
    (-1e-6, 1e-6, RATE, "finite and ≥ 0"),
    (1e-6, np.nan, RATE, "finite and ≥ 0"),
    (1e-6, 1e-6, 0.0, "positive number of Hz"),
    (1e-6, 1e-6, RATE, "rotor -1"),
])
def test_bad_psd_or_rate_is_rejected(r1_params, accel, angular, rate, message):
    with pytest.raises(ValueError, match=message):
        disturbance_params(r1_params, accel, angular, rate, rotor_psd=-1.0 if "rotor" in message else 0.0)
