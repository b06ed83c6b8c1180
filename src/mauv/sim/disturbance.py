"""Process disturbance: white random wrench and rotor accelerations on the plant (unmodelled forces
and speed-loop noise as a stochastic model).

A filter's process noise says "ν̇ = f(x, u) + w, w white with PSD q" (e.g. the hybrid EKF's
``accel_psd`` / ``angular_psd``, :class:`mauv.estimation.online.Tuning`). A simulated truth that has
no such w is *not* a sample of the model the filter assumes, and a NEES test on it reads
over-conservative on every axis the manoeuvre does not excite (Bar-Shalom, Li & Kirubarajan,
*Estimation with Applications to Tracking and Navigation*, 2001, §5.4: the truth of a consistency
test must be drawn from the filter's own model). This block makes the truth carry that w.

Model. Per base tick of length Δt a body acceleration w_k ~ N(0, diag(q)/Δt) is drawn and held
over the tick (zero-order hold), so the velocity increment it causes has variance q·Δt, the
discrete equivalent of white noise of PSD q (Maybeck, *Stochastic Models, Estimation and
Control* vol. 1, §4.9). The plant integrates M ν̇ = τ + τ_ext (thesis eq. 2.6 with the external
wrench), so the wrench that produces w is τ_d = M w with M = M_RB + M_A. The block adds τ_d to
its ``wrench`` input (e.g. a schedule's external wrench) and outputs the sum for the plant.

Rotors: the same construction on the rotor lag ω̇ = (ω_sp − ω)/τ + ω̇_ext (per-rotor, independent:
e.g. an ESC's speed-loop noise), output ``rotor_accel`` for
:class:`mauv.vehicle.block.DisturbedPlantBlock`. At a fixed set-point it makes each rotor an
Ornstein–Uhlenbeck process of stationary variance q_ω τ/2.

Params :class:`DisturbanceParams`: ``accel_std`` (6, per-tick 1σ of w: m/s² for x, y, z and
rad/s² for roll, pitch, yaw), ``mass`` (6 × 6, M) and ``rotor_std`` (n, rad/s² per tick). Build
them with :func:`disturbance_params` from PSDs. Input ``wrench`` (6, body, N and N·m); outputs
``wrench`` (6), ``disturbance`` (6, the τ_d alone) and ``rotor_accel`` (n).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

from mauv.core.block import Block
from mauv.core.pytree import pytree_dataclass

Array = Any
WRENCH = ("x", "y", "z", "k", "m", "n")


@pytree_dataclass
class DisturbanceParams:
    """``accel_std`` (6): per-tick 1σ of the body acceleration w; ``mass`` (6, 6): M = M_RB + M_A;
    ``rotor_std`` (n): per-tick 1σ of each rotor's ω̇_ext."""

    accel_std: Array
    mass: Array
    rotor_std: Array


def disturbance_params(vp, accel_psd, angular_psd, rate_hz: float, rotor_psd=0.0) -> DisturbanceParams:
    """Per-tick σ = √(q·f) of a white acceleration of PSD ``accel_psd`` ((m/s²)²/Hz; one value or
    one per body axis x, y, z), ``angular_psd`` ((rad/s²)²/Hz; one or three values) and of an
    independent rotor acceleration of PSD ``rotor_psd`` ((rad/s²)²/Hz, one or one per rotor) for
    a block updated at ``rate_hz``; M from the vehicle parameters ``vp``.
    """
    n = len(np.atleast_1d(vp.thrusters.spin))
    psd = np.concatenate([np.broadcast_to(np.asarray(accel_psd, float), 3),
                          np.broadcast_to(np.asarray(angular_psd, float), 3),
                          np.broadcast_to(np.asarray(rotor_psd, float), n)])
    if not (np.all(np.isfinite(psd)) and np.all(psd >= 0)):
        raise ValueError(f"disturbance PSDs must be finite and ≥ 0, got accel {accel_psd!r}, angular "
                         f"{angular_psd!r}, rotor {rotor_psd!r}")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"disturbance rate_hz must be a positive number of Hz, got {rate_hz!r}")
    from mauv.vehicle.plant import mass_matrix

    std = np.sqrt(psd * rate_hz)
    return DisturbanceParams(accel_std=std[:6], mass=np.asarray(mass_matrix(vp), float), rotor_std=std[6:])


@dataclass(frozen=True)
class ProcessDisturbance(Block):
    """τ_out = τ_in + M w, w ~ N(0, diag(accel_std²)), and ω̇_ext ~ N(0, diag(rotor_std²)), drawn
    at every update (module docstring)."""

    inputs: ClassVar[tuple[str, ...]] = ("wrench",)

    def __post_init__(self):
        self.output_labels.update({"wrench": WRENCH, "disturbance": WRENCH})

    def init(self, params: DisturbanceParams, key):
        return key

    def step(self, params: DisturbanceParams, state, inputs, t):
        key, k_w, k_r = jax.random.split(state, 3)
        dtype = params.accel_std.dtype
        w = params.accel_std * jax.random.normal(k_w, (6,), dtype=dtype)
        tau_d = (params.mass @ w[:, None])[:, 0]
        rotor = params.rotor_std * jax.random.normal(k_r, params.rotor_std.shape, dtype=dtype)
        return key, {"wrench": inputs["wrench"] + tau_d, "disturbance": tau_d, "rotor_accel": rotor}
